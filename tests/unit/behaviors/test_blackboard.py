"""The /mmpa/ blackboard keys: initial values, first-failure reason."""

from __future__ import annotations

import py_trees
import pytest
from py_trees.common import Status

from behaviors import blackboard as bb
from mmpa_bt.reasons import Reason
from tests.fakes.harness import fresh_blackboard_fixture

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)


def test_init_sets_every_declared_key():
    storage = py_trees.blackboard.Blackboard.storage
    assert {k for k in storage if k.startswith("/mmpa/")} == {f"/mmpa/{k}" for k in bb.KEYS}
    assert bb.get("reason") is None and bb.get("ipe_iterations") == [] and bb.get("motions") == []
    assert bb.get("ipe_converged") is False and bb.get("dT_B") is None


def test_first_failure_wins_last_failure_follows():
    assert bb.fail_with(Reason.IPE_UNREACHABLE, "first", node="ipe") == Status.FAILURE
    bb.fail_with("EXECUTION_FAULT", "second", node="move_named")
    assert bb.get("reason") == "IPE_UNREACHABLE" and bb.get("reason_message") == "first"
    assert bb.get("last_failure") == {"reason": "EXECUTION_FAULT", "message": "second", "node": "move_named"}


def test_unknown_reason_code_is_a_bug():
    with pytest.raises(ValueError):
        bb.fail_with("NOT_A_REASON", "x")


def test_init_resets_a_previous_run():
    bb.fail_with(Reason.NAV_FAILED, "x")
    bb.init_blackboard()
    assert bb.get("reason") is None and bb.get("last_failure") is None


def test_undeclared_keys_are_rejected():
    with pytest.raises(KeyError, match="undeclared"):
        bb.make_client("x", read=("typo_key",))
