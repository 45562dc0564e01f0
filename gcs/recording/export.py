"""Exports of a recorded mission, for investigators and for evaluation tools.

  export_mot        MOTChallenge tracks: frame (1-based, recorded order), id, left, top, w, h, conf, x, y, z
                    (x, y = ground east/north metres when known, else -1)
  export_tags_csv   every tag set: t (mission s), UTC, method, track, watch, name (consented only), conf, state
  export_postures_csv  every posture: t, UTC, src, subject, t on the source's clock, posture, probabilities
  export_geojson    the drone's trail and each person's trail (LineStrings, lon/lat) with who they were, and
                    the alerts as points
  export_clip       an annotated video clip (MJPEG AVI) drawn the way the live view draws it
  export_report     one self-contained HTML page: summary, models and configuration, alerts and their
                    acknowledgements, events, plots (posture timelines, tag confidence, accuracy against
                    time when the ground truth is known, altitude and battery)
Times in files are mission seconds (from the mission's first record) beside UTC.
"""
from __future__ import annotations

import base64
import csv
import html
import io
import json
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from fusion.geodesy import enu_to_geo
from fusion.types import POSTURE_LABELS, GeoPoint
from gcs.recording.replay import Mission

EXPORTS = ("mot", "tags", "postures", "geojson", "clip", "report")


def _utc(m: Mission, t_s: float) -> str:
    start = float(m.meta("started_unix", "0") or 0)
    clock0 = float(m.meta("started_clock_s", "0") or 0)
    if not start:
        return ""
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(start + t_s - clock0)) + \
        f".{int((start + t_s - clock0) % 1 * 1000):03d}Z"


def _track_numbers(m: Mission) -> dict[str, int]:
    ids = [r[0] for r in m.con.execute("SELECT track_id FROM tracks GROUP BY track_id ORDER BY min(t_s)")]
    out: dict[str, int] = {}
    used: set[int] = set()
    for tid in ids:  # keep a number already in the id ("v12" -> 12) when it is free
        digits = "".join(c for c in tid if c.isdigit())
        n = int(digits) if digits else None
        if n is not None and n > 0 and n not in used:
            out[tid] = n
            used.add(n)
    nxt = 1
    for tid in ids:
        if tid not in out:
            while nxt in used:
                nxt += 1
            out[tid] = nxt
            used.add(nxt)
    return out


def export_mot(m: Mission, out: Path) -> Path:
    numbers = _track_numbers(m)
    frame_no = {seq: k + 1 for k, (seq,) in enumerate(m.con.execute("SELECT seq FROM frames ORDER BY seq"))}
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        for seq, tid, x1, y1, x2, y2, score, e, n in m.con.execute(
                "SELECT frame_seq, track_id, x1, y1, x2, y2, score, east_m, north_m FROM tracks ORDER BY frame_seq, "
                "track_id"):
            if seq not in frame_no:
                continue
            w.writerow([frame_no[seq], numbers[tid], f"{x1:.2f}", f"{y1:.2f}", f"{x2 - x1:.2f}", f"{y2 - y1:.2f}",
                        f"{score:.3f}", -1 if e is None else f"{e:.3f}", -1 if n is None else f"{n:.3f}", -1])
    return out


def _names(m: Mission) -> dict[str, str]:
    return {w: p.name for w, p in m.profiles_at(m.t1_s + 1).items() if p.consent and p.name}


def export_tags_csv(m: Mission, out: Path) -> Path:
    names = _names(m)
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "utc", "method", "track_id", "watch_id", "name", "confidence", "state"])
        for t, method, tr, wid, conf, state in m.con.execute(
                "SELECT s.t_s, s.method, t.track_id, t.watch_id, t.confidence, t.state FROM tags AS t JOIN tag_sets "
                "AS s ON s.id = t.set_id ORDER BY s.method, s.t_s, t.track_id"):
            w.writerow([f"{t - m.t0_s:.3f}", _utc(m, t), method, tr, wid or "", names.get(wid, "") if wid else "",
                        f"{conf:.3f}", state])
    return out


def export_postures_csv(m: Mission, out: Path) -> Path:
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "utc", "src", "subject_id", "t_source_s", "posture", "p_stand", "p_walk", "p_jump",
                    "p_fall"])
        for t, src, subj, tsrc, post, probs in m.con.execute(
                "SELECT t_s, src, subject_id, t_source_s, posture, probs FROM postures ORDER BY t_s"):
            p = json.loads(probs) if probs else []
            w.writerow([f"{t - m.t0_s:.3f}", _utc(m, t), src, subj, "" if tsrc is None else f"{tsrc:.3f}", post,
                        *[f"{x:.3f}" for x in p], *[""] * (4 - len(p))])
    return out


def _origin(m: Mission) -> GeoPoint | None:
    for (cam,) in m.con.execute("SELECT camera FROM frames WHERE camera IS NOT NULL LIMIT 1"):
        d = json.loads(cam)
        if d.get("origin"):
            return GeoPoint(*d["origin"])
    row = m.con.execute("SELECT home_latitude_deg, home_longitude_deg, home_altitude_m FROM telemetry WHERE "
                        "home_latitude_deg IS NOT NULL LIMIT 1").fetchone()
    return GeoPoint(*row) if row else None


def _en_to_lonlat(e: float, n: float, o: GeoPoint) -> list[float]:
    g = enu_to_geo(o, e, n)
    return [round(g.longitude_deg, 7), round(g.latitude_deg, 7)]


def _majority_watch(m: Mission) -> dict[str, tuple[str | None, float]]:
    """Per track: the watch it was tagged with most often (live tags), and the share of its tag sets."""
    counts: dict[str, Counter] = defaultdict(Counter)
    for tr, wid, state in m.con.execute("SELECT t.track_id, t.watch_id, t.state FROM tags AS t JOIN tag_sets AS s "
                                        "ON s.id = t.set_id WHERE s.method = 'live'"):
        counts[tr][wid if state == "tagged" else None] += 1
    out = {}
    for tr, c in counts.items():
        wid, k = c.most_common(1)[0]
        out[tr] = (wid, k / sum(c.values()))
    return out


def export_geojson(m: Mission, out: Path, *, max_points: int = 5000) -> Path:
    feats = []
    drone = [(t, lat, lon, alt) for t, lat, lon, alt in m.con.execute(
        "SELECT t_s, latitude_deg, longitude_deg, absolute_altitude_m FROM telemetry WHERE latitude_deg IS NOT NULL "
        "ORDER BY t_s")]
    if drone:
        step = max(1, len(drone) // max_points)
        pts = drone[::step]
        feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [
            [round(lon, 7), round(lat, 7), round(alt or 0.0, 2)] for _, lat, lon, alt in pts]},
            "properties": {"kind": "drone", "t_s": [round(t - m.t0_s, 2) for t, *_ in pts],
                           "start_utc": _utc(m, pts[0][0]), "end_utc": _utc(m, pts[-1][0])}})
    origin = _origin(m)
    names = _names(m)
    who = _majority_watch(m)
    if origin is not None:
        trails: dict[str, list] = defaultdict(list)
        for tid, t, e, n in m.con.execute("SELECT track_id, t_s, east_m, north_m FROM tracks WHERE east_m IS NOT "
                                          "NULL ORDER BY t_s"):
            trails[tid].append((t, e, n))
        for tid, pts in trails.items():
            step = max(1, len(pts) // max_points)
            pts = pts[::step]
            wid, share = who.get(tid, (None, 0.0))
            coords = [_en_to_lonlat(e, n, origin) for _, e, n in pts]
            geom = {"type": "LineString", "coordinates": coords} if len(coords) > 1 else \
                {"type": "Point", "coordinates": coords[0]}
            feats.append({"type": "Feature", "geometry": geom, "properties": {
                "kind": "person", "track_id": tid, "watch_id": wid, "name": names.get(wid) if wid else None,
                "tag_share": round(share, 3), "t_s": [round(t - m.t0_s, 2) for t, *_ in pts]}})
        for a in m.alerts_until(m.t1_s + 1):
            if a.position_en_m is not None:
                feats.append({"type": "Feature", "geometry": {"type": "Point",
                                                              "coordinates": _en_to_lonlat(*a.position_en_m, origin)},
                              "properties": {"kind": "alert", "alert": a.kind, "message": a.message,
                                             "subject": a.subject, "t_s": round(a.t_s - m.t0_s, 2),
                                             "acknowledged": a.acknowledged_s is not None}})
    out.write_text(json.dumps({"type": "FeatureCollection", "features": feats,
                               "properties": {"mission": m.path.name}}))
    return out


def export_clip(m: Mission, out: Path, t0_s: float | None = None, t1_s: float | None = None, *,
                method: str = "live", fps: float | None = None) -> Path:
    """The frames between t0 and t1 (mission seconds; default: the first 30 s of video) with boxes,
    skeletons, watch id / name / posture / confidence drawn by ui.overlay, as MJPEG AVI."""
    import cv2

    from ui.model import people_rows
    from ui.overlay import draw_hud, draw_people

    times = m.frame_times()
    if len(times) == 0:
        raise ValueError(f"{m.path.name} has no video to export")
    a = times[0] if t0_s is None else m.t0_s + t0_s
    b = a + 30.0 if t1_s is None else m.t0_s + t1_s
    seqs = [r for r in m.con.execute("SELECT seq, t_s FROM frames WHERE t_s >= ? AND t_s <= ? ORDER BY t_s", (a, b))]
    if not seqs:
        raise ValueError(f"no frames between {a - m.t0_s:.1f} s and {b - m.t0_s:.1f} s")
    if fps is None:
        fps = (len(seqs) - 1) / (seqs[-1][1] - seqs[0][1]) if len(seqs) > 1 and seqs[-1][1] > seqs[0][1] else 15.0
    writer = None
    try:
        for seq, t in seqs:
            frame = m.frame_by_seq(seq)
            img = frame.image.copy()
            rows = people_rows(m.tracks_of_frame(seq), m.tags_at(t, method=method), m.posture_estimates_at(t),
                               m.watches_at(t), m.profiles_at(t), now_s=t, frame_arrival_s=t)
            draw_people(img, rows)
            draw_hud(img, f"{m.path.name}  {_utc(m, t)}  t={t - m.t0_s:.1f} s  frame {seq}  tags: {method}")
            if writer is None:
                h, w = img.shape[:2]
                writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), float(fps), (w, h))
                if not writer.isOpened():
                    raise RuntimeError(f"OpenCV cannot write {out}")
            writer.write(img)
    finally:
        if writer is not None:
            writer.release()
    return out


# ---------------------------------------------------------------- the HTML report

def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def accuracy_over_time(m: Mission, *, method: str = "live", bin_s: float = 5.0) -> list[tuple[float, float, int]]:
    """(bin start, share of tracks whose tag matches the ground truth, tracks compared) per time bin.
    A track without a watch counts as right when the station said unknown."""
    truth = m.truth_by_time()
    if not truth:
        return []
    truth_times = np.array([t for t, _ in truth], float)
    bins: dict[int, list[int]] = defaultdict(lambda: [0, 0])
    for sid, t in m.con.execute("SELECT id, t_s FROM tag_sets WHERE method = ? ORDER BY t_s", (method,)):
        i = int(np.searchsorted(truth_times, t, side="right")) - 1
        if i < 0 or t - truth_times[i] > 2.0:
            continue
        known = truth[i][1]
        k = int((t - m.t0_s) // bin_s)
        for tr, wid, state in m.con.execute("SELECT track_id, watch_id, state FROM tags WHERE set_id = ?", (sid,)):
            if tr not in known:
                continue
            said = wid if state == "tagged" else None
            bins[k][0] += int(said == known[tr])
            bins[k][1] += 1
    return [(k * bin_s, ok / n, n) for k, (ok, n) in sorted(bins.items()) if n]


def export_report(m: Mission, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ui.review import POSTURE_COLOURS

    info = m.info()
    names = _names(m)
    sections = []
    e = html.escape

    def table(rows, head) -> str:
        return ("<table><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in head) + "</tr>" + "".join(
            "<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows) + "</table>")

    summary = [("mission", info.mission_id), ("station", info.station_id), ("status", info.status),
               ("source", info.source), ("started (UTC)", info.started_utc),
               ("duration", f"{info.duration_s:.1f} s"), ("frames", info.frames), ("telemetry rows", info.telemetry),
               ("watches", ", ".join(info.watches) or "none"), ("alerts", info.alerts),
               ("tag methods", ", ".join(m.methods()) or "none"), ("size", f"{info.size_bytes / 1e6:.1f} MB")]
    sections.append("<h2>Summary</h2>" + table(summary, ("", "")))

    cfg = m.config()
    models = m.models()
    cfg_rows = [(k, json.dumps(v)[:160]) for k, v in cfg.items() if k in ("fusion", "tracker", "video", "station")]
    sections.append("<h2>Models and configuration</h2>" + table([(n, v, s[:16]) for n, (v, s) in models.items()],
                                                                  ("model file", "version", "sha256"))
                    + table(cfg_rows, ("section", "settings")))

    alerts = m.alerts_until(m.t1_s + 1)
    sections.append("<h2>Alerts</h2>" + (table([(f"{a.t_s - m.t0_s:.1f}", _utc(m, a.t_s), a.kind, a.severity,
                                                 a.subject, a.message,
                                                 "" if a.acknowledged_s is None else
                                                 f"{a.acknowledged_s - m.t0_s:.1f} s by {a.acknowledged_by}")
                                                for a in alerts],
                                               ("t (s)", "UTC", "kind", "severity", "subject", "message",
                                                "acknowledged")) if alerts else "<p>none</p>"))
    ev = [x for x in m.events() if x.kind != "alert"]
    sections.append("<h2>Events</h2>" + (table([(f"{x.t_s - m.t0_s:.1f}", x.kind, x.text) for x in ev[:300]],
                                               ("t (s)", "kind", "what")) if ev else "<p>none</p>"))

    # people: intervals in view per watch
    people = []
    for w in info.watches:
        spans = m.intervals(w)
        people.append((w, names.get(w, "(no consent)" if w not in names else ""), len(spans),
                       f"{sum(s.t1_s - s.t0_s for s in spans):.0f} s",
                       "; ".join(f"{s.t0_s - m.t0_s:.0f}–{s.t1_s - m.t0_s:.0f} s" for s in spans[:6])))
    if people:
        sections.append("<h2>People</h2>" + table(people, ("watch", "name", "intervals", "tagged in view",
                                                           "when (first 6)")))

    plots = []
    acc_methods = [(meth, accuracy_over_time(m, method=meth)) for meth in m.methods()]
    acc_methods = [(meth, a) for meth, a in acc_methods if a]
    if acc_methods:
        fig, ax = plt.subplots(figsize=(9, 3))
        for meth, a in acc_methods:
            ax.plot([x[0] for x in a], [100 * x[1] for x in a], marker=".", label=meth)
        ax.set_xlabel("mission time (s)")
        ax.set_ylabel("tags right (%)")
        ax.set_ylim(0, 105)
        ax.set_title("Identity accuracy against ground truth")
        ax.legend()
        ax.grid(alpha=0.3)
        plots.append(("accuracy", _png(fig)))
    subjects = list(info.watches) + [r[0] for r in m.con.execute(
        "SELECT DISTINCT subject_id FROM postures WHERE src = 'video' ORDER BY subject_id LIMIT 40")]
    if m.con.execute("SELECT count(*) FROM postures").fetchone()[0]:
        subjects = [s for s in subjects if m.posture_timeline(s)][:60]
        fig, ax = plt.subplots(figsize=(9, 0.3 * len(subjects) + 1.2))
        for i, s in enumerate(subjects):
            tl = m.posture_timeline(s)
            for (t, p), nxt in zip(tl, tl[1:] + [(tl[-1][0] + 0.5, "")]):
                ax.broken_barh([(t - m.t0_s, max(nxt[0] - t, 0.05))], (i - 0.4, 0.8),
                               color=POSTURE_COLOURS.get(p, "#777"))
        ax.set_yticks(range(len(subjects)), [f"{s} {names.get(s, '')}".strip() for s in subjects], fontsize=7)
        ax.set_xlabel("mission time (s)")
        ax.set_title("Posture timelines (watches, then video tracks)")
        handles = [plt.Rectangle((0, 0), 1, 1, color=POSTURE_COLOURS[p]) for p in POSTURE_LABELS]
        ax.legend(handles, POSTURE_LABELS, ncol=5, fontsize=7, loc="upper right")
        plots.append(("postures", _png(fig)))
    conf = m.con.execute("SELECT s.t_s, avg(t.confidence), sum(t.state = 'tagged'), count(*) FROM tags AS t JOIN "
                         "tag_sets AS s ON s.id = t.set_id WHERE s.method = 'live' GROUP BY s.id ORDER BY s.t_s"
                         ).fetchall()
    if conf:
        fig, ax = plt.subplots(figsize=(9, 2.6))
        ax.plot([c[0] - m.t0_s for c in conf], [c[2] for c in conf], label="tracks tagged")
        ax.plot([c[0] - m.t0_s for c in conf], [c[3] for c in conf], label="tracks", alpha=0.6)
        ax2 = ax.twinx()
        ax2.plot([c[0] - m.t0_s for c in conf], [c[1] for c in conf], color="k", alpha=0.4, label="mean confidence")
        ax2.set_ylim(0, 1)
        ax.set_xlabel("mission time (s)")
        ax.set_title("Live tags")
        ax.legend(loc="upper left", fontsize=7)
        plots.append(("tags", _png(fig)))
    tel = m.con.execute("SELECT t_s, relative_altitude_m, battery_remaining_pct FROM telemetry ORDER BY t_s").fetchall()
    if tel:
        step = max(1, len(tel) // 4000)
        tel = tel[::step]
        fig, ax = plt.subplots(figsize=(9, 2.6))
        ax.plot([r[0] - m.t0_s for r in tel], [r[1] for r in tel], label="altitude (m)")
        ax2 = ax.twinx()
        ax2.plot([r[0] - m.t0_s for r in tel], [r[2] if r[2] is not None else np.nan for r in tel], color="tab:orange",
                 label="battery (%)")
        ax.set_xlabel("mission time (s)")
        ax.set_ylabel("altitude (m)")
        ax2.set_ylabel("battery (%)")
        ax.set_title("Flight")
        plots.append(("flight", _png(fig)))
    sections.append("<h2>Plots</h2>" + "".join(f"<div data-plot='{k}'><img src='{src}'></div>" for k, src in plots))

    out.write_text(f"""<!doctype html><html><head><meta charset="utf-8"><title>AeroTag mission {e(info.mission_id)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1000px}} table{{border-collapse:collapse;margin:.5em 0}}
td,th{{border:1px solid #ccc;padding:2px 6px;font-size:13px;text-align:left}} img{{max-width:100%}}</style></head>
<body><h1>AeroTag mission report: {e(info.mission_id)}</h1>{''.join(sections)}
<p style="color:#888;font-size:11px">generated {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())} by gcs</p>
</body></html>""")
    return out


def export_all(mission: str | Path, out_dir: str | Path | None = None, *, what: list[str] | None = None,
               clip: tuple[float, float] | None = None) -> dict[str, Path]:
    """Every export that applies to the mission (no clip or MOT file without video) into `out_dir`
    (default: MISSION/exports, which a purge deletes)."""
    what = list(what or EXPORTS)
    bad = [w for w in what if w not in EXPORTS]
    if bad:
        raise ValueError(f"unknown export {', '.join(bad)} (known: {', '.join(EXPORTS)})")
    with Mission.open(mission) as m:
        out = Path(out_dir) if out_dir else m.path / "exports"
        out.mkdir(parents=True, exist_ok=True)
        has_video = m.info().frames > 0
        done: dict[str, Path] = {}
        if "mot" in what and has_video:
            done["mot"] = export_mot(m, out / "tracks.txt")
        if "tags" in what:
            done["tags"] = export_tags_csv(m, out / "tags.csv")
        if "postures" in what:
            done["postures"] = export_postures_csv(m, out / "postures.csv")
        if "geojson" in what:
            done["geojson"] = export_geojson(m, out / "trails.geojson")
        if "clip" in what and has_video:
            done["clip"] = export_clip(m, out / "clip.avi", *(clip or (None, None)))
        if "report" in what:
            done["report"] = export_report(m, out / "report.html")
    return done
