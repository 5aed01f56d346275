"""Files that cannot lie: every bad file of issue 12 fed to ``mmpa validate`` and ``mmpa run``.

Each case copies the taught task and its bundle, breaks one thing (recomputing the checksum
where the attack would), and runs the real command line as a user would. Passing means:
``validate`` exits 1 and ``run`` exits 2, each with one line that names the file (and the field
or what is wrong), no traceback, and nothing was run. The bundle swap is tried with a failure
injected at each of its steps (:func:`check_bundle_swap`).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import yaml

from mmpa_bt.bench.fault_rig import ROOT
from mmpa_bt.bench.security_bus import Check

CLI_TIMEOUT_S = 120.0


def _copy_task(task: Path, dest: Path) -> Path:
    """A copy of ``task`` and its bundle under ``dest``; returns the copied task file."""
    dest.mkdir(parents=True, exist_ok=True)
    spec = yaml.safe_load(task.read_text())
    bundle = task.parent / spec["bundle"]
    shutil.copytree(bundle, dest / bundle.name)
    out = dest / task.name
    shutil.copy2(task, out)
    return out


def _bundle_of(task: Path) -> Path:
    return task.parent / yaml.safe_load(task.read_text())["bundle"]


def _rehash(bundle: Path, name: str) -> None:
    """Recompute ``files.<name>.sha256`` in bundle.yaml, as an attacker who edits a file would."""
    manifest_path = bundle / "bundle.yaml"
    manifest = yaml.safe_load(manifest_path.read_text())
    manifest["files"][name]["sha256"] = hashlib.sha256((bundle / name).read_bytes()).hexdigest()
    manifest_path.write_text(yaml.safe_dump(manifest, sort_keys=False))


def _truncate(path: Path, fraction: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


def corrupt_truncated_ply(task: Path) -> str:
    b = _bundle_of(task)
    _truncate(b / "reference.ply")
    _rehash(b, "reference.ply")
    return "reference.ply"


def corrupt_truncated_npz(task: Path) -> str:
    b = _bundle_of(task)
    _truncate(b / "reference_rgbd.npz")
    _rehash(b, "reference_rgbd.npz")
    return "reference_rgbd.npz"


def corrupt_outside_file(task: Path) -> str:
    b = _bundle_of(task)
    manifest_path = b / "bundle.yaml"
    manifest = yaml.safe_load(manifest_path.read_text())
    target = Path("/etc/passwd")
    manifest["files"]["../../../../../../etc/passwd"] = {"sha256": hashlib.sha256(target.read_bytes()).hexdigest()}
    manifest_path.write_text(yaml.safe_dump(manifest, sort_keys=False))
    return "bundle.yaml"


def corrupt_deep_nesting(task: Path) -> str:
    spec = yaml.safe_load(task.read_text())
    node: dict = {"stop_arm": {}}
    for _ in range(150):
        node = {"sequence": {"children": [node]}}
    spec["tree"] = node
    task.write_text(json.dumps(spec))      # JSON is YAML; PyYAML's own dumper recurses too deep for this
    return task.name


def corrupt_huge_integer(task: Path) -> str:
    spec = {"version": 1, "task": "valve", "bundle": yaml.safe_load(task.read_text())["bundle"],
            "tree": {"retry": {"attempts": "ATTEMPTS", "child": {"ipe": {}}}}}
    task.write_text(yaml.safe_dump(spec, sort_keys=False).replace("ATTEMPTS", "9" * 5000).replace("'", ""))
    return task.name


def corrupt_huge_file(task: Path) -> str:
    text = task.read_text()
    with open(task, "w") as f:
        f.write(text)
        line = "# " + "x" * 1022 + "\n"
        for _ in range(59 * 1024):          # 59 MiB of comments
            f.write(line)
    return task.name


#: (name, corruption) -> each returns the file name the error must name
CASES: list[tuple[str, Callable[[Path], str]]] = [
    ("truncated reference.ply with a matching sha256", corrupt_truncated_ply),
    ("truncated reference_rgbd.npz with a matching sha256", corrupt_truncated_npz),
    ("bundle.yaml lists a file outside the bundle", corrupt_outside_file),
    ("task file: 150 nested sequences", corrupt_deep_nesting),
    ("task file: attempts with 5000 digits", corrupt_huge_integer),
    ("task file of 59 MiB", corrupt_huge_file),
]


def _mmpa(*args: str) -> tuple[int, str, float]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "mmpa_bt.app.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=CLI_TIMEOUT_S)
    return proc.returncode, proc.stderr + proc.stdout, time.monotonic() - t0


def _one_line(output: str) -> list[str]:
    return [x for x in output.splitlines() if x.strip()]


def check_bad_files(task: Path, out: Path) -> list[Check]:
    """Each case: ``mmpa validate`` exits 1 and ``mmpa run`` exits 2 with one line naming the file."""
    checks = []
    for i, (name, corrupt) in enumerate(CASES):
        copied = _copy_task(task, out / f"case{i}")
        named = corrupt(copied)
        v_code, v_out, v_s = _mmpa("validate", str(copied))
        r_code, r_out, r_s = _mmpa("run", str(copied), "--quiet", "--out", str(out / f"case{i}-run"))
        v_lines, r_lines = _one_line(v_out), _one_line(r_out)
        # validate prints a header line per file ("<file>: invalid") then the problem; run prints the problem
        v_ok = v_code == 1 and "Traceback" not in v_out and any(named in x for x in v_lines) and len(v_lines) <= 2
        r_ok = r_code == 2 and "Traceback" not in r_out and len(r_lines) == 1 and named in r_lines[0]
        no_run = not (out / f"case{i}-run" / "report.json").exists()
        checks.append(Check(f"file: {name}", v_ok and r_ok and no_run,
                            f"validate exit {v_code} ({v_s:.1f} s), run exit {r_code} ({r_s:.1f} s): "
                            f"{(r_lines or ['(nothing printed)'])[-1][:200]}"
                            + ("" if no_run else "; a report was written (something ran)")))
    return checks


def check_bundle_swap(task: Path, out: Path) -> list[Check]:
    """A failure injected at every step of the bundle swap leaves a complete bundle at the task's path."""
    from mmpa_bt.task.swap_trials import swap_failure_trials

    trials = swap_failure_trials(_copy_task(task, out / "swap"))
    bad = [t for t in trials if not t.complete]
    detail = (f"{len(trials)} steps, a failure injected at each: after each, a complete bundle "
              f"({', '.join(sorted({t.which for t in trials}))}) loads at the task's path")
    if bad:
        detail = "; ".join(f"step {t.step} ({t.what}): {t.detail}" for t in bad)
    return [Check("file: bundle swap interrupted at every step", bool(trials) and not bad, detail)]


def check_teach_keeps_task_file(out: Path) -> list[Check]:
    """Teaching again never overwrites an operator's edited task file: ``NAME.new.yaml`` beside it."""
    out.mkdir(parents=True, exist_ok=True)
    code1, out1, _ = _mmpa("teach", "valve", "--out", str(out), "--quiet")
    task = out / "valve.yaml"
    edited = (task.read_text() if task.is_file() else "") + "# the operator's edit\n"
    if task.is_file():
        task.write_text(edited)
    code2, out2, _ = _mmpa("teach", "valve", "--out", str(out))
    new = out / "valve.new.yaml"
    kept = task.is_file() and task.read_text() == edited
    said = "valve.new.yaml" in out2
    ok = code1 == 0 and code2 == 0 and kept and new.is_file() and said
    return [Check("file: teaching again keeps the operator's task file", ok,
                  f"teach exit {code1} then {code2}; valve.yaml {'kept as edited' if kept else 'CHANGED'}; "
                  f"valve.new.yaml {'written' if new.is_file() else 'missing'}"
                  f"{' and named in the output' if said else ' (not named in the output)'}")]
