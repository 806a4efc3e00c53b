"""The analysis runs candidate fits in threads and keeps recent rollouts: neither may change a
result. Rollouts from several threads at once equal the sequential ones bit for bit, a cached
rollout is the one computed, and the analysis with one worker equals the one with three."""
import threading

import numpy as np

from tactile_iht.mismatch.analyze import analyze
from tactile_iht.mismatch.fit import ROLLOUT_CACHE, Problem
from tactile_iht.mismatch.model import Channel, State
from tactile_iht.mismatch.replay import EngineParams, Replayer
from tactile_iht.mismatch.synthetic import generate
from tactile_iht.sim.scene import SceneConfig


def test_rollouts_from_two_threads_equal_the_sequential_ones():
    rec, _ = generate("contact", {}, 4, 1.5)
    rep = Replayer(SceneConfig(object=rec.meta["object"]), rec)
    params = [[EngineParams(mass_scale=1.5), EngineParams(tilt=np.array([0.1, 0.0]))],
              [EngineParams(pad_friction=0.4), EngineParams(act_delay=0.01)]]
    seq = [rep.run(p) for p in params]
    par = [None, None]

    def work(i):
        for _ in range(3):   # repeated, so the two threads' rollouts overlap in time
            par[i] = rep.run(params[i])

    th = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    [t.start() for t in th]
    [t.join() for t in th]
    for a, b in zip(seq, par):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x.qpos, y.qpos)
            np.testing.assert_array_equal(x.qvel, y.qvel)
    # the candidates really differ (so equal results are not all the same rollout)
    assert np.abs(seq[0][0].obj_pos - seq[1][0].obj_pos).max() > 1e-5


def test_problem_rolls_out_each_engine_state_once_and_evicts_the_oldest():
    rec, _ = generate("free", {}, 5, 1.0)
    cfg = SceneConfig(object="none")
    prob = Problem([Channel(Replayer(cfg, rec))], [])
    n0 = prob.evals                     # the baseline replay for the noise scales
    a, b = State(), State()
    b.engine.viscous = np.full(16, 0.02)
    s1 = prob.simulate(prob.train, [a, b, a])[0]
    assert prob.evals == n0 + 1         # the no-effect state was cached by __init__, b is new
    assert s1[0] is s1[2] and s1[0] is not s1[1]
    again = prob.simulate(prob.train, [b])[0][0]
    assert again is s1[1] and prob.evals == n0 + 1
    fresh = prob.train[0].rep.run([b.engine])[0]
    np.testing.assert_array_equal(again.qpos, fresh.qpos)
    # fill the cache past its size: the least recently used entry (b) is rolled out again
    many = []
    for i in range(ROLLOUT_CACHE):
        s = State()
        s.engine.coulomb = np.full(16, 1e-3 * (i + 1))
        many.append(s)
    for i in range(0, ROLLOUT_CACHE, 8):
        prob.simulate(prob.train, many[i:i + 8])
    n1 = prob.evals
    prob.simulate(prob.train, [b])
    assert prob.evals == n1 + 1


def test_analysis_with_one_worker_equals_the_threaded_one():
    tr, _ = generate("contact", {"object_mass": {"scale": 1.6}}, 31, 5.0, "excite")
    ho, _ = generate("contact", {"object_mass": {"scale": 1.6}}, 1031, 5.0, "task")
    cfg = SceneConfig(object=tr.meta["object"])
    only = ["actuation_delay", "tilt", "object_mass", "contact_friction", "taxel_crosstalk"]
    a1 = analyze(cfg, [tr], [ho], progress=lambda s: None, only=only, workers=1)
    a3 = analyze(cfg, [tr], [ho], progress=lambda s: None, only=only, workers=3)
    assert a1.verdict == a3.verdict
    key = ("dbic", "held_gain", "train_rss_after")
    assert [[c[k] for k in key] for c in a1.candidates] == [[c[k] for k in key] for c in a3.candidates]
    assert [x["effects"] for x in a1.accepted] == [x["effects"] for x in a3.accepted]
    assert "object_mass" in [e["effect"] for x in a1.accepted + a1.ambiguous for e in x["effects"]]
