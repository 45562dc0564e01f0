"""`gcs eval mission-tracks`: the tracker re-run on a recorded mission's detections, scored by truth."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fusion.types import Detection, Frame
from gcs import cli
from gcs.recording.recorder import Recorder

RED, GREEN = (0, 0, 220), (0, 200, 0)  # BGR shirts


def _record(root) -> str:
    """Two people, red and green. Red walks right; at frame 6 green steps out from behind red, into
    the place red's track predicts, and hides red (no detection, under half visible) until frame 10,
    when red is back, ahead of green."""
    rec = Recorder.create(root, station_id="t")
    for seq in range(1, 16):
        img = np.full((240, 400, 3), 90, np.uint8)
        red = (100 + 4 * seq - 15, 80, 100 + 4 * seq + 15, 160)
        green = (100 + 4 * seq - 15, 80, 100 + 4 * seq + 15, 160)
        if seq >= 10:
            red = (red[0] + 45, 80, red[2] + 45, 160)
        hidden = 6 <= seq < 10
        people = ([("g", None, green, 1.0)] if seq >= 6 else []) + [("r", "w01", red, 0.0 if hidden else 1.0)]
        for _, _, b, vis in people[::-1]:
            if vis:
                colour = RED if b is red else GREEN
                img[b[1]:b[3], b[0]:b[2]] = colour
        t = seq / 5.0
        rec.put_frame(t, Frame(seq, t, t, img))
        rec.put_detections(t, seq, [Detection(tuple(map(float, b)), 0.9) for _, _, b, vis in people if vis])
        rec.put_truth(t, {"seq": seq, "t_capture_s": t, "people": [
            {"person_id": p, "watch_id": w, "box_xyxy": list(b), "ground_en_m": [0.0, 0.0],
             "visible_fraction": vis} for p, w, b, vis in people]})
    rec.close(3.2)
    return str(rec.path)


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("missions"))


def test_the_colour_gate_keeps_the_hidden_persons_id_off_the_other_one(mission, capsys):
    rc = cli.main(["eval", "mission-tracks", mission, "--json", "--params",
                   '{"match_max_app": 0, "adopt_on_confirm": false, "n_init": 2}', "--params", '{"n_init": 2}'])
    assert rc == 0
    plain, gated = json.loads(capsys.readouterr().out)["runs"]
    assert plain["purity"] < 1.0  # IoU alone gave red's id to green for the frames red was hidden
    assert gated["purity"] == 1.0 and gated["ids_per_person"] == {"g": 1, "r": 1}
    assert gated["frames"] == 15 and gated["recall"] > 0.8


def test_bad_input_is_a_clear_error(mission, tmp_path, capsys):
    assert cli.main(["eval", "mission-tracks", str(tmp_path / "none")]) == 2
    assert "not a mission folder" in capsys.readouterr().err
    assert cli.main(["eval", "mission-tracks", mission, "--params", "{bad json"]) == 2
    assert "mission-tracks" in capsys.readouterr().err
    assert cli.main(["eval", "mission-tracks", mission, "--params", '{"no_such_setting": 1}']) == 2
    assert "no_such_setting" in capsys.readouterr().err
