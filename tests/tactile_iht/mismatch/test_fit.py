"""fit(): the Levenberg-Marquardt fit on a problem with a known least-squares answer.

The rollouts are replaced by a closed-form curve, y = a exp(-b t), so every expectation is
computed independently (scipy's least_squares, or the closed-form amplitude at a fixed rate)."""
import numpy as np
from scipy.optimize import least_squares

from tactile_iht.mismatch.fit import fit
from tactile_iht.mismatch.library import Effect
from tactile_iht.mismatch.model import State

T = np.linspace(0.0, 3.0, 400)
SIGMA = 0.01


def _set(st: State, th: np.ndarray) -> None:
    st.engine.tilt = np.array(th, float)      # any two-vector engine field carries (a, b)


def decay(hi: float = 5.0) -> Effect:
    return Effect("decay", "engine", ("a", "b"), "-", 0.0, 0.0, hi, 1e-4, (), _set, "test curve")


class Curve:
    """Stands in for fit.Problem: one 'recording' y, and a 'rollout' that is the curve at the
    state's parameters. Counts the rollouts asked for."""

    def __init__(self, y: np.ndarray):
        self.y, self.train, self.held, self.evals = y, [object()], [], 0

    def simulate(self, chans, states):
        self.evals += len(states)
        return [list(states) for _ in chans]

    def vector(self, chans, sims, st):
        a, b = sims[0].engine.tilt
        r = (self.y - a * np.exp(-b * T)) / SIGMA
        return r, [("q", 0, (len(r), 1))]


def _model(th):
    return th[0] * np.exp(-th[1] * T)


def test_fit_reaches_the_least_squares_solution_of_a_nonlinear_curve():
    y = 2.0 * np.exp(-1.5 * T) + 0.02 * np.sin(37 * T)      # a deterministic misfit
    ref = least_squares(lambda th: (y - _model(th)) / SIGMA, x0=[1.0, 1.0], xtol=1e-12, ftol=1e-12).x
    f = fit(Curve(y), [decay()], State(), np.array([1.0, 1.0]))
    np.testing.assert_allclose(f.theta, ref, rtol=1e-3)
    assert f.rss < f.rss0


def test_a_parameter_held_at_its_bound_does_not_stop_the_other():
    # the true rate (3.0) is beyond the upper bound (2.0): the rate stays at the bound, and the
    # amplitude is the least-squares amplitude at that rate, sum(y e) / sum(e e) with e = exp(-2 t)
    y = 1.5 * np.exp(-3.0 * T)
    e = np.exp(-2.0 * T)
    a_at_bound = float(y @ e / (e @ e))
    f = fit(Curve(y), [decay(hi=2.0)], State(), np.array([1.0, 1.0]))
    assert f.theta[1] == 2.0
    assert abs(f.theta[0] - a_at_bound) < 2e-3 * a_at_bound


def test_a_fit_started_at_its_optimum_costs_no_trial_rollout():
    # the linear model promises nothing: the fit ends after the start and its Jacobian (1 + 2
    # rollouts), without trying a step
    y = 2.0 * np.exp(-1.5 * T) + 0.02 * np.sin(37 * T)
    opt = least_squares(lambda th: (y - _model(th)) / SIGMA, x0=[1.0, 1.0], xtol=1e-12, ftol=1e-12).x
    prob = Curve(y)
    f = fit(prob, [decay()], State(), opt)
    np.testing.assert_allclose(f.theta, opt)
    assert prob.evals == 1 + 1 + 2       # the no-effect residual, the start, two perturbations


class Substitutes(Curve):
    """Two effects that are substitutes (an amplitude split between two parameters, as an extra
    object mass and a rigid internal mass are): y = (a1 + a2) exp(-t)."""

    def vector(self, chans, sims, st):
        e = sims[0].engine
        r = (self.y - (e.mass_scale + e.internal_mass) * np.exp(-T)) / SIGMA
        return r, [("q", 0, (len(r), 1))]


def test_a_joint_fit_of_substitutes_starts_from_one_single_fit_not_both():
    from tactile_iht.mismatch.analyze import _best_start

    def put(attr):
        return lambda st, th: setattr(st.engine, attr, float(th[0]))

    a = Effect("a1", "engine", ("a",), "-", 0.0, 0.0, 5.0, 1e-3, (), put("mass_scale"), "test")
    b = Effect("a2", "engine", ("a",), "-", 0.0, 0.0, 5.0, 1e-3, (), put("internal_mass"), "test")
    st = State()
    st.engine.mass_scale = 0.0
    prob = Substitutes(2.0 * np.exp(-T))
    # each single fit alone found the whole amplitude (2.0); both together would double it
    x0 = _best_start(prob, [a, b], st, [np.array([2.0, 2.0]), np.array([2.0, 0.0]), np.array([0.0, 2.0])])
    assert float(x0.sum()) == 2.0
