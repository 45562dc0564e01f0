"""aerotag's decision rule and its fast paths: what a pilot would notice, and that the shortcuts are exact."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from fusion.identity import VideoObs, WatchObs, make_matcher
from fusion.identity_sim import SimSetting, run_matcher, score, simulate
from fusion.methods.aerotag import _NP, _assignment, _matmul, _WatchStore


def _full_problem(cost, unknown):
    n, nw = cost.shape
    full = np.full((n, nw + n), 1e9)
    full[:, :nw] = cost
    full[np.arange(n), nw + np.arange(n)] = unknown
    return full


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 8), st.integers(0, 8), st.integers(0, 10_000), st.booleans())
def test_assignment_is_the_hungarian_optimum_with_or_without_the_shortcut(n, nw, seed, ties):
    rng = np.random.default_rng(seed)
    cost = rng.integers(-3, 3, (n, nw)).astype(float) if ties else rng.normal(0, 3, (n, nw))
    rows, cols = _assignment(cost, -1.0)
    full = _full_problem(cost, -1.0)
    r_ref, c_ref = linear_sum_assignment(full)
    assert list(rows) == list(range(n)) and len(set(cols.tolist())) == n
    assert full[rows, cols].sum() == pytest.approx(full[r_ref, c_ref].sum())
    if not ties:  # a unique optimum: the very same pairs
        assert list(cols) == list(c_ref)


def test_blocked_matmul_is_the_product():
    rng = np.random.default_rng(0)
    for shape in ((1, 5, 3), (10_000, 11, 11), (101, 5, 1100), (7, 3, 0)):
        a, b = rng.normal(size=shape[:2]), rng.normal(size=shape[1:])
        assert np.allclose(_matmul(a, b), a @ b)


def test_watch_store_finds_each_watchs_nearest_sample_through_late_arrivals_forgetting_and_growth():
    # 20 watches (the table grows its rows), up to ~80 samples each within the horizon (its width grows),
    # a tenth of them late, the horizon passing the old ones: every lookup is each watch's nearest
    # sample it still holds, within the tolerance, at the query time shifted by the watch's offset
    rng = np.random.default_rng(3)
    store = _WatchStore()
    nw = 20
    offsets = rng.uniform(-2.0, 2.0, nw)
    held: list[list[tuple[float, float, np.ndarray | None]]] = [[] for _ in range(nw)]
    for w in range(nw):
        assert store.add_watch() == w
        store.offset[w] = float(offsets[w])
    t = 0.0
    for k in range(1500):
        t += float(rng.exponential(0.1))
        w = int(rng.integers(nw))
        ts = t + offsets[w] - (float(rng.uniform(0.0, 2.0)) if rng.random() < 0.1 else 0.0)
        heading = float(k)  # identifies the sample
        vec = None if rng.random() < 0.3 else np.eye(_NP)[k % _NP]
        store.add(w, ts, vec, heading)
        held[w].append((ts, heading, vec))
        if k % 50 == 49:
            store.horizon = t - 8.0
            q = t - 5.0 + np.linspace(-3.0, 2.0, 11)
            got = store.lookup(q, 0.3)
            assert got.shape == (nw, len(q), _NP + 1)
            for v in range(nw):
                live = [x for x in held[v] if x[0] >= store.horizon + offsets[v]]
                for j, qt in enumerate(q + offsets[v]):
                    near = min(live, key=lambda x: abs(x[0] - qt), default=None)
                    if near is None or abs(near[0] - qt) > 0.3:
                        assert np.isnan(got[v, j]).all()
                    else:
                        assert got[v, j, _NP] == near[1]
                        want = np.full(_NP, np.nan) if near[2] is None else near[2]
                        assert np.array_equal(got[v, j, :_NP], want, equal_nan=True)


def _first_tag_step(n_watches: int, steps: int = 12) -> int | None:
    """Steps until v1 is tagged w1 when only w1 agrees with it and n_watches - 1 others never do."""
    m = make_matcher("aerotag", delay_s=0.0)
    seq = ["walk", "walk", "stand", "stand", "jump", "walk"] * 3
    for k in range(steps):
        t = float(k)
        m.add_watch(WatchObs(t, "w1", seq[k]))
        for j in range(1, n_watches):
            m.add_watch(WatchObs(t, f"x{j}", "fall"))  # v1 never falls: these disagree every step
        tag = m.add_video_step(t, [VideoObs(t, "v1", seq[k])])["v1"]
        if tag.watch_id is not None:
            assert tag.watch_id == "w1"
            return k
    return None


def test_unknown_needs_more_evidence_the_more_watches_could_match_by_chance():
    few, many = _first_tag_step(3), _first_tag_step(60)
    assert few is not None and many is not None
    assert few < many  # with 60 watches one agreeing step is not enough; with 3 it is


def test_a_flat_threshold_is_still_available():
    m = make_matcher("aerotag", no_watch_prior=None, tag_threshold_nats=50.0)
    for k in range(10):
        m.add_watch(WatchObs(float(k), "w1", "walk"))
        tag = m.add_video_step(float(k), [VideoObs(float(k), "v1", "walk")])["v1"]
    assert tag.watch_id is None  # 50 nats are not reached in 10 s
    with pytest.raises(ValueError, match="no_watch_prior"):
        make_matcher("aerotag", no_watch_prior=1.0)


def test_swaps_hand_over_the_neighbours_watch_not_any_watch():
    """Crowded, swapping ids, people without watches: switches only to a neighbour's watch keep
    the people without a watch *unknown* more often and the tags right more often."""
    s = SimSetting(n_persons=20, noise=0.2, duration_s=150, split_noise=True, swap_prob=0.3,
                   no_watch_frac=0.2, absent_watches=4, motion=True, soft=True)
    run = simulate(s, seed=4)
    assert run.n_swaps >= 5
    res = {}
    for transfer in (False, True):
        tags = run_matcher("aerotag", run.events, swap_transfer=transfer)
        bare = [w is None for t, tr, w, _ in tags if run.person_watch[run.truth_person[(t, tr)]] is None]
        res[transfer] = (score(run, tags).mota, float(np.mean(bare)))
    assert res[True][0] > res[False][0]
    assert res[True][1] > res[False][1]
