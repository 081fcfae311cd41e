"""The touchdown's impulse in the friction cone (controller.contact.landing_cone, issue 14
item 2): near the ground, ahead of the stance foot, the swing NMPC plans the tip's horizontal
speed within mu_plan times its downward speed. On the swing problems recorded from the strict
nominal (`nominal-contact` with the inner loop's contact projection), the plans without the
row land fast sideways; with it they do not."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import record_solves

from biped_codegen.control import Controller, ControllerConfig, nlp
from biped_codegen.scenarios import SCENARIOS


def _controller(landing_cone: bool) -> Controller:
    d = copy.deepcopy(SCENARIOS["nominal-contact"]["controller"])
    d["contact"]["landing_cone"] = landing_cone
    d["solver"] = {"method": "gauss-newton-python", "compile_nlp": False}
    return Controller(config=ControllerConfig.from_dict(d))


def _excess(ctrl: Controller, U: np.ndarray, P: np.ndarray) -> float:
    """Largest |xdot_e| - mu_plan max(-ydot_e, 0) over the planned steps where the tip is
    ahead and below landing_height (m/s; 0 where there is none)."""
    c = ctrl.cfg.contact
    ys, _ = ctrl.problems[("swing", False)].predict(U, P)
    ys = np.asarray(ys)
    out = 0.0
    for k in range(ys.shape[1]):
        xe, ye = ys[nlp.Y_TIP_X, k], ys[nlp.Y_TIP_Y, k]
        dxe, dye = ys[nlp.Y_DTIP_X, k], ys[nlp.Y_DTIP_Y, k]
        if xe > 0.0 and ye < c.landing_height:
            out = max(out, abs(dxe) - c.mu_plan * max(-dye, 0.0))
    return out


@pytest.fixture(scope="module")
def landings():
    """The recorded swing solves whose plan without the row breaks it by > 0.05 m/s."""
    off = _controller(False)
    rec = [(U0, P) for key, U0, P in record_solves(
        "nominal-contact", 2.3, ("controller.contact.inner_projection=true",))
        if key == ("swing", False)]
    out = []
    for U0, P in rec:
        U, _ = off.solvers[("swing", False)].solve(U0, P)
        if _excess(off, U, P) > 0.05:
            out.append((U0, P, _excess(off, U, P)))
    return out


def test_landing_cone_keeps_the_landing_speed_in_the_cone(landings):
    assert len(landings) >= 3, "the recorded walk should contain sideways landings"
    on = _controller(True)
    before = np.array([e for _, _, e in landings])
    after = np.array([_excess(on, on.solvers[("swing", False)].solve(U0, P)[0], P)
                      for U0, P, _ in landings])
    assert np.all(after < before), (before, after)
    # a landing of a walk (up to 0.5 m/s too fast sideways) is brought into the cone; the
    # last plans of the run, 2.8-5.3 m/s off as the robot falls, only less so (the torques
    # are at their limits)
    walk = before <= 0.5
    assert walk.sum() >= 3 and np.all(after[walk] <= 0.01), (before, after)


def test_landing_cone_is_off_by_default():
    assert ControllerConfig().contact.landing_cone is False
    assert not _controller(False).cfg.contact.landing_cone
