"""The prediction's options (``controller.solver.options``: prediction_substeps,
prediction_dynamics, prediction_jacobian): the defaults build today's graph, the variants
predict the same model (inline = external to rounding, one RK4 sub-step close to two), the
Jacobian modes agree, and the CasADi functions codegen saves load and match the library. The
prediction's ``*_fixed_p`` externals are their functions, with the same Jacobian except the
parameters' block, which they leave out."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from biped_codegen.compiled import LibraryError
from biped_codegen.control.config import ControllerConfig
from biped_codegen.control.nlp import PREDICTION_OPTIONS, Problem, prediction_options
from biped_codegen.control.series import SERIES
from biped_codegen.control.solvers import NlpSol, gn_loop
from biped_codegen.params import FIXED_P_SUFFIX, default_params
from biped_codegen.poses import start_pose


def _cfg(**options) -> ControllerConfig:
    base = ControllerConfig()
    return replace(base, solver=replace(base.solver, options=options))


def _problem(model, cfg: ControllerConfig, which: int = 1, dsp: bool = False) -> Problem:
    name, joints, terms = SERIES[which]
    p = default_params()
    return Problem(f"{name}_{'dsp' if dsp else 'ssp'}", joints, dsp, terms, cfg, model, 0.02,
                   (p.heel, p.toe))


def _c_text(prob: Problem) -> str:
    gen = ca.CodeGenerator("x.c", {"with_header": False})
    for f in prob.jit_functions():
        gen.add(f)
    return gen.dump()


def _data(prob: Problem, rng) -> tuple[np.ndarray, np.ndarray]:
    """(U, P) near the start pose, torques up to 30 N m."""
    n = prob.layout.horizon
    theta = start_pose()
    P = prob.layout.pack(x0=np.concatenate((theta, rng.uniform(-0.3, 0.3, 5))),
                         plan=rng.uniform(-30, 30, (5, n)), p=default_params().vector(),
                         tau_hat=np.zeros(5), rear_rel=-0.1, s_offset=0.0, step_length=0.2,
                         u_prev=np.zeros(5))
    return rng.uniform(-30, 30, prob.n_u), P


def test_defaults_build_todays_graph(model):
    explicit = _cfg(**PREDICTION_OPTIONS)
    for dsp in (False, True):
        assert _c_text(_problem(model, ControllerConfig(), dsp=dsp)) == \
            _c_text(_problem(model, explicit, dsp=dsp))


def test_options_are_checked():
    assert prediction_options(ControllerConfig()) == PREDICTION_OPTIONS
    for bad in ({"prediction_substeps": 0}, {"prediction_dynamics": "sympy"},
                {"prediction_jacobian": "both"}, {"prediction_substeps": True}):
        with pytest.raises(ValueError, match="controller.solver.options.prediction_"):
            prediction_options(_cfg(**bad))
    # the Gauss-Newton loop accepts them beside 'loop', and still refuses other keys
    assert gn_loop(_cfg(prediction_substeps=1, loop="python").solver) == "python"
    with pytest.raises(ValueError, match="Gauss-Newton takes only"):
        gn_loop(_cfg(nope=1).solver)


@pytest.mark.parametrize("dsp", [False, True])
def test_variants_predict_the_same_model(model, dsp):
    rng = np.random.default_rng(3)
    base = _problem(model, ControllerConfig(), dsp=dsp)
    U, P = _data(base, rng)
    y0, th0 = (np.asarray(a) for a in base.predict(U, P))
    inline = _problem(model, _cfg(prediction_dynamics="inline"), dsp=dsp)
    y1, th1 = (np.asarray(a) for a in inline.predict(U, P))
    assert np.max(np.abs(th1 - th0)) < 1e-10 and np.max(np.abs(y1 - y0)) < 1e-10
    one = _problem(model, _cfg(prediction_substeps=1), dsp=dsp)
    _, th2 = one.predict(U, P)
    err = np.max(np.abs(np.asarray(th2) - th0))
    assert 0 < err < 1e-3  # RK4 with one sub-step of 20 ms: close, not identical


@pytest.mark.parametrize("dsp", [False, True])
def test_jacobian_modes_agree(model, dsp):
    rng = np.random.default_rng(4)
    probs = {mode: _problem(model, _cfg(prediction_jacobian=mode), which=0, dsp=dsp)
             for mode in ("auto", "forward", "reverse")}
    U, P = _data(probs["auto"], rng)
    J = {mode: np.asarray(p.resjac(U, P)[1]) for mode, p in probs.items()}
    scale = max(np.max(np.abs(J["auto"])), 1.0)
    assert np.max(np.abs(J["forward"] - J["auto"])) <= 1e-12 * scale
    assert np.max(np.abs(J["reverse"] - J["auto"])) <= 1e-9 * scale


def test_inline_expands_to_one_sx_graph(model):
    inline = _problem(model, _cfg(prediction_dynamics="inline"), which=2)
    external = _problem(model, _cfg(prediction_dynamics="external"), which=2)
    assert inline.jit_expand and not external.jit_expand
    # jit expands them (only when not cached) to one SX graph
    for f in inline.jit_functions():
        assert f.expand(f.name(), {"cse": True}).is_a("SXFunction")


def test_saved_casadi_functions_match_the_library(model):
    rng = np.random.default_rng(5)
    theta, dtheta = start_pose(), rng.uniform(-1, 1, 5)
    u, p = rng.uniform(-50, 50, 5), default_params().vector()
    f = model.casadi_function("forward_dynamics")
    assert f.is_a("SXFunction") and model.casadi_function("forward_dynamics") is f
    assert np.max(np.abs(np.asarray(f(theta, dtheta, u, p)).ravel()
                         - model.forward_dynamics(theta, dtheta, u, p))) < 1e-9
    saved = model.manifest["casadi_functions"]
    assert {"forward_dynamics", "dsp_dynamics", "base_reaction", "nmpc_outputs"} <= set(saved)
    with pytest.raises(LibraryError, match="make codegen"):
        model.casadi_function("energy")


def test_nlpsol_hessian_option_is_checked(model):
    cfg = replace(ControllerConfig(), solver=replace(ControllerConfig().solver,
                                                     method="ipopt",
                                                     options={"hessian": "bfgs"}))
    with pytest.raises(ValueError, match="options.hessian"):
        NlpSol(_problem(model, cfg, which=2), cfg.solver, cfg.soft.rho)
    # the exact Hessian needs the dynamics inline: the compiled ones have first derivatives only
    exact = replace(cfg, solver=replace(cfg.solver, options={"hessian": "exact"}))
    with pytest.raises(ValueError, match="prediction_dynamics = 'inline'"):
        NlpSol(_problem(model, exact, which=2), exact.solver, exact.soft.rho)


PREDICTED = ("forward_dynamics", "dsp_dynamics", "base_reaction", "nmpc_outputs")


@pytest.mark.parametrize("name", PREDICTED)
def test_fixed_p_twins_differ_only_in_the_parameter_block(model, name):
    """The same values; the same Jacobian with respect to every input but p (through the
    compiled jac_ functions casadi.external uses); with respect to p structurally zero where
    the function's own Jacobian is not."""
    rng = np.random.default_rng(6)
    full, fixed = model.external(name), model.external(name + FIXED_P_SUFFIX)
    assert fixed.n_in() == full.n_in() and fixed.n_out() == full.n_out()
    ins = [ca.MX.sym(full.name_in(i), full.sparsity_in(i)) for i in range(full.n_in())]
    values = []
    for i in range(full.n_in()):
        n = full.sparsity_in(i).numel()
        values.append({"theta": start_pose() + rng.uniform(-0.2, 0.2, 5),
                       "p": default_params().vector()}.get(full.name_in(i),
                                                           rng.uniform(-3, 3, n)))
    a, b = full.call(ins), fixed.call(ins)
    for o in range(full.n_out()):
        va, vb = (np.asarray(ca.Function("v", ins, [x[o]])(*values)) for x in (a, b))
        assert np.max(np.abs(vb - va)) <= 1e-12 * max(np.max(np.abs(va)), 1.0)
        for i in range(full.n_in()):
            ja, jb = ca.jacobian(a[o], ins[i]), ca.jacobian(b[o], ins[i])
            Ja, Jb = (np.asarray(ca.Function("j", ins, [j])(*values)) for j in (ja, jb))
            if full.name_in(i) == "p":
                assert jb.nnz() == 0 and np.max(np.abs(Ja)) > 1e-3
            else:
                assert np.max(np.abs(Jb - Ja)) <= 1e-10 * max(np.max(np.abs(Ja)), 1.0)


@pytest.mark.parametrize("dsp", [False, True])
def test_the_prediction_calls_the_fixed_p_twins(model, dsp):
    """The emitted NMPC (contact rows on, so the reactions are predicted too) calls only the
    twins (the swing NMPC's DSP terms use no nmpc_outputs)."""
    import re

    base = ControllerConfig()
    cfg = replace(base, contact=replace(base.contact, enabled=True))
    text = _c_text(_problem(model, cfg, dsp=dsp))
    accel = "dsp_dynamics" if dsp else "forward_dynamics"
    for name in (accel, "base_reaction", *(() if dsp else ("nmpc_outputs",))):
        assert re.search(rf"\b{name}{FIXED_P_SUFFIX}\(", text)
        assert re.search(rf"\bjac_{name}{FIXED_P_SUFFIX}\(", text)
    for name in PREDICTED:
        assert not re.search(rf"\b(jac_)?{name}\(", text)
