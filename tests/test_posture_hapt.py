"""UCI HAPT read from its old pandas pickle without pandas; windows and the class mapping."""
import gzip
import pickle

import numpy as np
import pytest

from fusion.types import POSTURES
from gcs.lab.hapt import OTHER, HaptError, load_recordings, windows


@pytest.fixture(scope="module")
def recordings():
    return load_recordings()


def test_all_subjects_and_experiments_are_rebuilt(recordings):
    assert len(recordings) == 61
    assert sorted({r.subject for r in recordings}) == list(range(1, 31))
    r = recordings[0]
    assert r.acc_m_s2.shape == r.gyro_rad_s.shape == (len(r.activity), 3) and r.rate_hz == 50.0
    labels = set(np.concatenate([x.activity for x in recordings]).tolist())
    assert labels == {-1, *range(1, 13)}
    standing = np.concatenate([x.acc_m_s2[x.activity == 5] for x in recordings])
    # g converted to m/s²; the phones read about 1.03 g at rest (uncalibrated), not 1 m/s² or 9.81 g
    assert np.linalg.norm(standing, axis=1).mean() == pytest.approx(9.81, abs=0.5)


def test_windows_are_6s_at_20hz_with_mapped_labels(recordings):
    w = windows(recordings[:4])
    assert w.acc_m_s2.shape[1:] == (120, 3) and w.gyro_rad_s.shape == w.acc_m_s2.shape
    assert set(w.label.tolist()) <= {POSTURES.index(p) for p in ("stand", "walk", "fall")} | {OTHER}
    walk = w.acc_m_s2[w.label == POSTURES.index("walk")]
    stand = w.acc_m_s2[w.label == POSTURES.index("stand")]
    assert walk.std(axis=1).mean() > 3 * stand.std(axis=1).mean()


def test_corrupt_or_foreign_pickles_are_refused(tmp_path):
    bad = tmp_path / "bad.pkl.gz"
    bad.write_bytes(b"not gzip")
    with pytest.raises(HaptError, match="not a readable"):
        load_recordings(bad)

    class Evil:
        def __reduce__(self):
            import os
            return (os.system, ("true",))

    with gzip.open(tmp_path / "evil.pkl.gz", "wb") as f:
        pickle.dump({1: [Evil()]}, f)
    with pytest.raises(HaptError, match="unexpected class"):
        load_recordings(tmp_path / "evil.pkl.gz")
