"""A watch on a wrist: a still watch reads still at any orientation (a level forearm, a watch being
read) and raises no alert; a fall (an impact, then lying still) reads fall and raises the critical
alert from the watch alone; an impact without the lying (a jump landing) does not. The committed
ONNX model and the station's PostureEngine, fed ImuBatches the way the bus delivers them."""
import numpy as np
import pytest

from fusion.types import ImuBatch, StationState, VehicleState, WatchProfile, WatchStatus
from fusion.watch_posture import WINDOW_SAMPLES, gravity_frame_features
from fusion.wrist_fall import FallGate

G = 9.80665
RATE = 50.0


@pytest.fixture(scope="module")
def model():
    from fusion.watch_posture import WatchPostureModel

    return WatchPostureModel(threads=1)


def _rotations(n, rng):
    from gcs.lab.training.watch import random_rotations

    return random_rotations(n, rng)


def _batches(acc, gyro, watch_id="w01", per=25):
    return [ImuBatch(watch_id, k, i / RATE, RATE, acc[i:i + per].astype(np.float32), gyro[i:i + per].astype(np.float32))
            for k, i in enumerate(range(0, len(acc), per))]


def _watch_only_alerts(batches):
    """Feed a watch's batches to the station's posture engine, one emission per 0.5 s, and its
    postures to the alert rules with the wearer out of view: (watch postures said, alerts)."""
    from gcs.stages.alerts import AlertRules
    from gcs.stages.posture import load_engine

    engine = load_engine({})
    rules = AlertRules({"fall": True})
    st = StationState()
    st.vehicle = VehicleState(arrival_s=0.0, connected=True)
    st.watches = {"w01": WatchStatus("w01", True, 0.0, 80.0)}
    st.profiles = {"w01": WatchProfile("w01", True, "Alice Martin", 34)}
    said, alerts, next_emit = [], [], 0.5
    for b in batches:
        engine.add_imu(b)
        t = b.t_watch_s + b.n / RATE
        if t >= next_emit:
            next_emit += 0.5
            for e in engine.estimate():
                said.append(e.posture)
                rules.add_posture(e)
            alerts += rules.step(st, t)
    return said, alerts


def _still(seconds, gravity_dir, rng, noise=0.03):
    n = int(seconds * RATE)
    u = np.asarray(gravity_dir, float) / np.linalg.norm(gravity_dir)
    return G * u + rng.normal(0, noise, (n, 3)), rng.normal(0, 0.005, (n, 3))


def test_still_watches_at_random_orientations_read_stand_never_fall(model):
    rng = np.random.default_rng(7)
    n = 48
    u = rng.normal(size=(n, 1, 3))
    u /= np.linalg.norm(u, axis=2, keepdims=True)
    acc = (G * u + rng.normal(0, 0.04, (n, WINDOW_SAMPLES, 3)) + rng.uniform(-0.1, 0.1, (n, 1, 3))).astype(np.float32)
    gyro = rng.normal(0, 0.005, (n, WINDOW_SAMPLES, 3)).astype(np.float32)
    labels, _ = model.classify(acc, gyro)
    assert "fall" not in labels
    assert labels.count("stand") == n
    # the network alone too: a still wrist is still whatever way it points
    assert (model.predict_proba(acc, gyro).argmax(1) == 0).all()


def test_the_model_answers_the_same_whichever_way_the_watch_is_turned(model):
    from gcs.lab.posture_data import sim_watch_stream

    acc, gyro, _, _ = sim_watch_stream(21, seed=0, seconds_per_posture=8.0)
    idx = np.arange(0, len(acc) - WINDOW_SAMPLES, 40)[:, None] + np.arange(WINDOW_SAMPLES)
    a, g = acc[idx], gyro[idx]
    R = _rotations(len(a), np.random.default_rng(3))
    ar, gr = np.einsum("nij,ntj->nti", R, a), np.einsum("nij,ntj->nti", R, g)
    x, xr = np.concatenate([a, g], 2), np.concatenate([ar, gr], 2)
    assert np.allclose(gravity_frame_features(x), gravity_frame_features(xr), atol=1e-3)
    p, pr = model.predict_proba(a, g), model.predict_proba(ar.astype(np.float32), gr.astype(np.float32))
    assert np.abs(p - pr).max() < 0.02
    assert (p.argmax(1) == pr.argmax(1)).mean() >= 0.95


def _turn(seconds, start, stop):
    """The wrist turning smoothly about its y axis from tilt `start` to `stop` (rad from face up)."""
    n = int(seconds * RATE)
    ang = start + (stop - start) * (1 - np.cos(np.linspace(0, np.pi, n))) / 2
    return G * np.stack([np.sin(ang), np.zeros(n), np.cos(ang)], 1), \
        np.stack([np.zeros(n), np.gradient(ang) * RATE, np.zeros(n)], 1)


def test_a_level_forearm_and_reading_the_watch_raise_no_alert():
    rng = np.random.default_rng(1)
    # seated, forearm level on a table, face up; raising the arm to read the watch (a quarter turn
    # in 0.8 s), reading it for 8 s, back down to the table
    seg = [_still(20, (0, 0, 1), rng), _turn(0.8, 0.0, np.pi / 2), _still(8, (1, 0, 0), rng),
           _turn(0.8, np.pi / 2, 0.0), _still(10, (0, 0, 1), rng)]
    acc = np.concatenate([s[0] for s in seg])
    gyro = np.concatenate([s[1] for s in seg])
    said, alerts = _watch_only_alerts(_batches(acc, gyro))
    assert "fall" not in said
    assert not [a for a in alerts if a.severity == "critical"]
    # emission k sees the 6 s up to (k + 1) * 0.5 s: from 6 s to 20 s the window is all level forearm
    assert set(said[12:39]) == {"stand"}
    assert set(said[-4:]) == {"stand"}


@pytest.fixture(scope="module")
def fall_stream():
    """A person stands, falls, lies still for 12 s, and the watch on their left wrist at 50 Hz."""
    from drivers.sim import human as H
    from drivers.sim.imu import Impairments, watch_imu

    m = H.simulate_person([H.stand(8), H.fall("forward"), H.lie(12)], seed=5, rate_hz=100.0)
    s = watch_imu(m, "left", Impairments(rate_hz=RATE), watch_id="w01", seed=5)
    return [b for _, b in s.batches(seed=5)]


def test_a_fall_then_lying_still_reads_fall_and_raises_the_critical_alert_from_the_watch(fall_stream):
    said, alerts = _watch_only_alerts(fall_stream)
    assert "fall" in said
    assert said[-1] == "fall"  # still lying: the fall holds
    falls = [a for a in alerts if a.kind == "fall"]
    assert len(falls) == 1 and falls[0].severity == "critical"
    assert "Alice Martin" in falls[0].message and "(watch)" in falls[0].message


def test_a_watch_that_goes_offline_and_returns_forgets_the_fall(fall_stream):
    from gcs.stages.posture import load_engine

    engine = load_engine({})
    next_emit = 0.5
    for b in fall_stream:
        engine.add_imu(b)
        if b.t_watch_s >= next_emit:
            next_emit += 0.5
            engine.estimate()
    assert engine.watch.falls.fallen("w01")
    engine.forget_watch("w01")
    assert not engine.watch.falls.fallen("w01")


def test_an_impact_without_lying_still_is_no_fall():
    from drivers.sim import human as H
    from drivers.sim.imu import Impairments, watch_imu

    m = H.simulate_person([H.stand(7), H.jump(3), H.stand(10), H.jump(1), H.stand(8)], seed=2, rate_hz=100.0)
    s = watch_imu(m, "right", Impairments(rate_hz=RATE), watch_id="w01", seed=2)
    assert np.linalg.norm(s.acc_m_s2, axis=1).max() > 2.5 * G  # the landings are impacts
    said, alerts = _watch_only_alerts([b for _, b in s.batches(seed=2)])
    assert "fall" not in said
    assert not [a for a in alerts if a.kind == "fall"]


def test_the_fall_gate_needs_impact_stillness_and_tilt_together():
    rng = np.random.default_rng(4)
    T = WINDOW_SAMPLES
    probs = np.tile([[0.9, 0.05, 0.0, 0.05]], (4, 1))

    def window(impact, still_after, tilt):
        a, _ = _still(6, (1, 0, 0), rng)
        a = a[:: int(RATE / 20)][:T]  # 20 Hz
        after = (0.0, 0.0, 1.0) if tilt else (1.0, 0.0, 0.0)
        a[50:] = G * np.asarray(after) + rng.normal(0, 0.03, (T - 50, 3))
        if impact:
            a[48] = [0, 0, 4 * G]
        if not still_after:
            a[80:] += rng.normal(0, 3.0, (T - 80, 3))
        return a

    acc = np.stack([window(True, True, True), window(False, True, True), window(True, False, True),
                    window(True, True, False)])
    gyro = np.zeros_like(acc)
    out = FallGate(rate_hz=20.0).apply(acc, gyro, probs)
    assert out[0, 3] > 0.9  # impact, lying still, at a new tilt: a fall
    assert (out[1:, 3] == 0).all() and np.allclose(out[1:, 0], 0.95)  # any one missing: still


@pytest.mark.parametrize("wrist", ["left", "right"])
def test_after_three_jumps_the_watch_reads_stand_again_within_three_seconds(wrist):
    """A label says what the wearer does at its window's end: three jumps (about 4 s) inside a 6 s
    window of standing are *jump* while they last and *stand* soon after, not for the window's 6 s
    (a model trained on one-posture windows said *jump* for 8 s after such a series, and the fusion
    read the wearer's own watch as disagreeing with the video)."""
    from drivers.sim import human as H
    from drivers.sim.imu import Impairments, watch_imu

    m = H.simulate_person([H.stand(10), H.jump(3), H.stand(12)], seed=3, rate_hz=100.0)
    jumping = np.flatnonzero(m.posture == "jump")
    t_end = m.t0_s + jumping[-1] / m.rate_hz  # the last jump's landing
    s = watch_imu(m, wrist, Impairments(rate_hz=RATE), watch_id="w01", seed=3)
    said, _ = _watch_only_alerts([b for _, b in s.batches(seed=3)])
    t = 0.5 * (1 + np.arange(len(said)))  # emission k at (k + 1) * 0.5 s, the newest sample's time
    lab = np.array(said)
    assert "jump" in set(lab[(t > t_end - 3.0) & (t <= t_end + 1.0)])  # the jumps are seen
    assert set(lab[t >= t_end + 3.0]) == {"stand"}  # and are over within 3 s of the last landing
    assert set(lab[(t >= 7.0) & (t < t_end - 5.0)]) == {"stand"}  # the window full: standing before
