"""fit(): the Levenberg-Marquardt fit on a problem with a known least-squares answer.

The rollouts are replaced by a closed-form curve, y = a exp(-b t), so every expectation is
computed independently (scipy's least_squares, or the closed-form amplitude at a fixed rate)."""
import numpy as np
import pytest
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


def test_a_fixed_parameter_stays_and_the_other_is_the_least_squares_answer_given_it():
    # rate held at 2.0: the amplitude is the closed-form sum(y e) / sum(e e), e = exp(-2 t); the
    # BIC counts one parameter
    y = 2.0 * np.exp(-1.5 * T) + 0.02 * np.sin(37 * T)
    e = np.exp(-2.0 * T)
    prob = Curve(y)
    f = fit(prob, [decay()], State(), np.array([1.0, 2.0]), fixed=np.array([False, True]))
    assert f.theta[1] == 2.0
    a_given = float(y @ e / (e @ e))
    assert abs(f.theta[0] - a_given) < 1e-3 * a_given      # LM stops at a relative gain of 1e-4
    assert f.se[1] == np.inf and f.fixed.tolist() == [False, True]
    assert f.dbic == pytest.approx(f.n_eff * np.log(f.rss / f.rss0) + 1 * np.log(f.n_eff))


def test_a_component_that_only_fits_the_training_data_is_pruned_on_held_out_data():
    from tactile_iht.mismatch.analyze import _prune

    class TwoCurves(Curve):
        """Training data with a second term b t that the held-out data do not have: the fit of
        (a, b) takes it, the held-out residual is lower without it."""

        def __init__(self):
            super().__init__(2.0 * np.exp(-T) + 0.3 * T)
            self.held = [object()]
            self.held_y = 2.0 * np.exp(-T)

        def vector(self, chans, sims, st):
            a, b = sims[0].engine.tilt
            y = self.held_y if chans is self.held else self.y
            r = (y - a * np.exp(-T) - b * T) / SIGMA
            return r, [("q", 0, (len(r), 1))]

    eff = Effect("two", "engine", ("a", "b"), "-", 0.0, -5.0, 5.0, 1e-4, (), _set, "test")
    prob = TwoCurves()
    prob._held_cache = {}
    f = fit(prob, [eff], State(), np.array([1.0, 0.1]))
    np.testing.assert_allclose(f.theta, [2.0, 0.3], atol=1e-3)
    g = _prune(prob, eff, State(), f)
    # b is fixed at 0; a is refitted to the training data given b = 0: sum(y e) / sum(e e)
    e = np.exp(-T)
    assert g.theta[1] == 0.0 and g.fixed.tolist() == [False, True]
    a_given = float(prob.y @ e / (e @ e))
    assert abs(g.theta[0] - a_given) < 1e-3 * a_given
    assert g.held_rss < f.held_rss


def test_the_com_is_fitted_across_gravity_in_the_object_frame():
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from tactile_iht.mismatch.analyze import _com_basis, gravity_in_object
    # an object turned 30 deg about world z, then rocking by +-2 deg about its own x: gravity
    # (world -z) in the object frame is -z throughout, turned by the rocking only
    rock = np.deg2rad(2.0) * np.sin(np.linspace(0, 6 * np.pi, 600))
    R = Rotation.from_euler("z", 30, degrees=True) * Rotation.from_rotvec(np.outer(rock, [1.0, 0.0, 0.0]))
    quat = R.as_quat()[:, [3, 0, 1, 2]]                          # wxyz
    chan = SimpleNamespace(rec=SimpleNamespace(obj_quat=quat), rep=SimpleNamespace(gravity=lambda p: np.array([0, 0, -9.81])))
    g, turn = gravity_in_object(SimpleNamespace(train=[chan]), State())
    np.testing.assert_allclose(g, [0.0, 0.0, -1.0], atol=1e-3)
    assert 1.8 < turn <= 2.0                                     # the 95th percentile of |rock|
    B = _com_basis(np.array([0.6, 0.8, 0.0]))
    np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(B[:, 2], [0.6, 0.8, 0.0])
    np.testing.assert_allclose(B[:, 0], [0.0, 0.0, 1.0])         # the object axis across gravity
