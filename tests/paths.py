"""Where the tests find the repository's files and the shared data beside it."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: ``shared/`` lies beside the repository (a clean clone in CI gets a copy there)
SHARED_DATA = REPO.parent / "shared" / "data"
EXAMPLE_TASK = REPO / "tasks" / "open_valve.yaml"
