"""AdaptPath behaviour: adapts only with a converged estimate."""

from __future__ import annotations

import numpy as np
import pytest
from py_trees.common import Status

from behaviors import blackboard as bb
from behaviors.adapt_path import AdaptPath
from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.task.nodes import AdaptPathParams
from tests.fakes.harness import fresh_blackboard_fixture, make_world

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)


def _set(**values):
    client = bb.make_client("test", write=tuple(values))
    for k, v in values.items():
        setattr(client, k, v)


def test_adapts_the_taught_path_by_the_converged_offset():
    w = make_world()
    dT_B = T_from_xyzrpy([0.03, -0.02, 0.004, 0.4, -0.3, 2.0])
    _set(dT_B=dT_B, ipe_converged=True)
    node = AdaptPath("adapt_path", w.ctx, AdaptPathParams())
    node.tick_once()
    assert node.status == Status.SUCCESS
    adapted = bb.get("adapted_path")
    taught = w.ctx.bundle.path
    assert len(adapted) == len(taught) and adapted.q is None and adapted.events == taught.events
    for T_new, T_old in zip(adapted.T_base_tcp, taught.T_base_tcp):
        np.testing.assert_allclose(T_new, dT_B @ T_old, atol=1e-12)
    event = w.events_of("adapt_path")[0]
    assert event["samples"] == len(taught)
    np.testing.assert_allclose(event["dT_B"], [0.03, -0.02, 0.004, 0.4, -0.3, 2.0], atol=1e-9)


@pytest.mark.parametrize("values", [dict(dT_B=None, ipe_converged=False),
                                    dict(dT_B=np.eye(4), ipe_converged=False),
                                    dict(dT_B=None, ipe_converged=True)])
def test_never_adapts_without_a_converged_estimate(values):
    w = make_world()
    _set(**values)
    node = AdaptPath("adapt_path", w.ctx, AdaptPathParams())
    node.tick_once()
    assert node.status == Status.FAILURE
    assert bb.get("reason") == "IPE_NOT_CONVERGED"
    assert "no converged estimate" in bb.get("reason_message")
    assert bb.get("adapted_path") is None
