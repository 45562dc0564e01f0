"""`gcs posture watch|video` on small npz files, with the committed ONNX models; bad input."""
import json
import re

import numpy as np
import pytest

from gcs.cli import main
from fusion.types import POSTURE_LABELS, POSTURES


@pytest.fixture(scope="module")
def sim_watch():
    from gcs.lab.posture_data import sim_watch_windows

    return sim_watch_windows(range(20, 22), seed=0, seconds_per_posture=20.0)


@pytest.fixture(scope="module")
def sim_video():
    from gcs.lab.posture_data import sim_video_windows

    return sim_video_windows(range(300, 302), seed=0, views_per_person=1, view_seed=2, seconds_per_posture=15.0)


def _read(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_watch_windows_at_50hz_are_classified_one_line_each(tmp_path, sim_watch):
    from fusion.watch_posture import resample

    # the simulated windows are at 20 Hz; hand the CLI 50 Hz windows, as a watch would record them
    x = np.stack([resample(w, 20.0, 50.0) for w in sim_watch.x])
    np.savez(tmp_path / "w.npz", acc=x[..., :3], gyro=x[..., 3:], rate_hz=50.0)
    assert main(["posture", "watch", str(tmp_path / "w.npz"), "-o", str(tmp_path / "out.jsonl")]) == 0
    rows = _read(tmp_path / "out.jsonl")
    assert [r["i"] for r in rows] == list(range(len(sim_watch)))
    assert all(r["posture"] in POSTURE_LABELS and set(r["probs"]) == set(POSTURES) for r in rows)
    assert all(abs(sum(r["probs"].values()) - 1) < 1e-3 for r in rows)
    said = np.array([POSTURES.index(r["posture"]) if r["posture"] != "unknown" else -1 for r in rows])
    known = said >= 0
    assert known.mean() > 0.8
    assert (said[known] == sim_watch.y[known]).mean() > 0.85  # people the model never saw


def test_video_windows_are_classified(tmp_path, sim_video):
    np.savez(tmp_path / "v.npz", keypoints=sim_video.x)
    assert main(["posture", "video", str(tmp_path / "v.npz"), "-o", str(tmp_path / "out.jsonl")]) == 0
    rows = _read(tmp_path / "out.jsonl")
    assert len(rows) == len(sim_video)
    said = np.array([POSTURES.index(r["posture"]) if r["posture"] != "unknown" else -1 for r in rows])
    known = said >= 0
    assert known.mean() > 0.8
    assert (said[known] == sim_video.y[known]).mean() > 0.9


def test_video_at_30hz_is_resampled_to_the_models_rate(tmp_path, sim_video):
    from fusion.video_posture import resample_frames

    x30 = resample_frames(sim_video.x[:20], 15.0, 30.0, 79)  # the same 2.6 s at 30 Hz
    np.savez(tmp_path / "v30.npz", keypoints=x30, rate_hz=30.0)
    np.savez(tmp_path / "v15.npz", keypoints=sim_video.x[:20])
    assert main(["posture", "video", str(tmp_path / "v30.npz"), "-o", str(tmp_path / "a.jsonl")]) == 0
    assert main(["posture", "video", str(tmp_path / "v15.npz"), "-o", str(tmp_path / "b.jsonl")]) == 0
    a, b = _read(tmp_path / "a.jsonl"), _read(tmp_path / "b.jsonl")
    assert sum(x["posture"] == y["posture"] for x, y in zip(a, b)) >= 18


@pytest.mark.parametrize("arrays, message", [
    ({"acc": np.zeros((2, 120, 3))}, "missing array"),
    ({"acc": np.zeros((2, 120, 3)), "gyro": np.zeros((2, 120, 3)), "rate_hz": -1.0}, "positive"),
    ({"acc": np.zeros((2, 120, 2)), "gyro": np.zeros((2, 120, 2)), "rate_hz": 20.0}, r"\(n, T, 3\)"),
    ({"acc": np.zeros((2, 60, 3)), "gyro": np.zeros((2, 60, 3)), "rate_hz": 20.0}, "less than the 6 s"),
])
def test_bad_watch_input_is_refused_with_a_message(tmp_path, capsys, arrays, message):
    np.savez(tmp_path / "bad.npz", **arrays)
    assert main(["posture", "watch", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "o.jsonl")]) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "o.jsonl").exists()


@pytest.mark.parametrize("arrays, message", [
    ({"kp": np.zeros((2, 40, 17, 3))}, "missing array"),
    ({"keypoints": np.zeros((2, 40, 13, 2))}, "COCO-17"),
    ({"keypoints": np.zeros((2, 10, 17, 3))}, "needs 40"),
])
def test_bad_video_input_is_refused_with_a_message(tmp_path, capsys, arrays, message):
    np.savez(tmp_path / "bad.npz", **arrays)
    assert main(["posture", "video", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "o.jsonl")]) == 2
    assert message in capsys.readouterr().err


def test_missing_or_corrupt_files(tmp_path, capsys):
    assert main(["posture", "video", str(tmp_path / "nope.npz"), "-o", str(tmp_path / "o.jsonl")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert main(["posture", "watch", str(tmp_path / "junk.npz"), "-o", str(tmp_path / "o.jsonl")]) == 2
    assert "not a readable" in capsys.readouterr().err
    np.savez(tmp_path / "v.npz", keypoints=np.zeros((1, 40, 17, 3)))
    assert main(["posture", "video", str(tmp_path / "v.npz"), "-o", str(tmp_path / "o.jsonl"),
                 "--model", str(tmp_path / "none.onnx")]) == 2
    assert "model not found" in capsys.readouterr().err


def test_all_missing_skeletons_are_unknown(tmp_path):
    np.savez(tmp_path / "v.npz", keypoints=np.zeros((3, 40, 17, 3), np.float32))
    assert main(["posture", "video", str(tmp_path / "v.npz"), "-o", str(tmp_path / "o.jsonl")]) == 0
    assert [r["posture"] for r in _read(tmp_path / "o.jsonl")] == ["unknown"] * 3
