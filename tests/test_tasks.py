"""The task catalogue (``nistbench.tasks``) and the primitives' thresholds (``nistbench.thresholds``): the data the
simulator builds from and the Manual estimator reads, against the NIST ATB1 drawings' numbers typed in here."""

from __future__ import annotations

import pytest

from nistbench.errors import SimError
from nistbench.tasks import TASKS, resolve_tasks, task
from nistbench.thresholds import CONTACT_FORCE_N, DROP_THRESHOLD_M

# NIST ATB1 holes (Factory assets of IsaacGymEnvs: docs/simulator.md), mm
NIST_HOLES_MM = {"round-12mm": (12.199,), "round-16mm": (16.499,), "rect-8x7mm": (8.14, 7.13),
                 "rect-12x8mm": (12.18, 8.14)}


def test_the_eight_tasks_of_the_paper_in_order():
    assert resolve_tasks("all") == ["round-12mm", "round-16mm", "rect-8x7mm", "rect-12x8mm", "dsub", "rj45", "usb",
                                    "waterproof"]
    assert resolve_tasks(" usb, dsub ,usb") == ["usb", "dsub"]  # stripped, in order, once each
    assert task("rj45").family == "connector" and task("round-12mm").shape == "round"


@pytest.mark.parametrize("name", sorted(NIST_HOLES_MM))
def test_peg_holes_are_the_boards(name):
    assert task(name).hole == pytest.approx(tuple(h / 1000 for h in NIST_HOLES_MM[name]), abs=1e-9)
    assert task(name).depth == pytest.approx(0.009) and task(name).length == pytest.approx(0.05)


def test_a_task_record_carries_the_catalogues_geometry():
    spec = TASKS["usb"]
    info = spec.info
    assert (info.name, info.family, info.insertion_depth_m) == ("usb", "connector", spec.depth)
    assert info.hole_dims_m == spec.hole and info.clearance_m == min(spec.clearance)


@pytest.mark.parametrize("names, message", [("nope", "unknown task 'nope'"), ("", "no task given"),
                                            (["usb", "x"], "unknown task 'x'")])
def test_unknown_or_no_task_is_one_line(names, message):
    with pytest.raises(SimError, match=message):
        resolve_tasks(names)


def test_the_policy_and_manual_read_the_same_thresholds():
    from nistbench.estimation.manual import Manual
    from nistbench.sim.policy import PolicyConfig

    policy = PolicyConfig()
    assert (policy.contact_force_n, policy.drop_threshold_m) == (CONTACT_FORCE_N, DROP_THRESHOLD_M) == (1.5, 0.0005)
    manual = Manual().fit()
    assert (manual.contact_force_n_, manual.drop_threshold_m_) == (CONTACT_FORCE_N, DROP_THRESHOLD_M)
    tuned = Manual(contact_force_n=2.0, drop_threshold_m=0.001).fit()
    assert (tuned.contact_force_n_, tuned.drop_threshold_m_) == (2.0, 0.001)
