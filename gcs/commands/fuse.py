"""`gcs fuse OBS.jsonl -o TAGS.jsonl [--method NAME]`: offline identity fusion on posture observations.

In (JSON Lines, sorted by t): {"t": 12.0, "src": "video", "id": "v3", "posture": "walk"} and
{"t": 11.6, "src": "watch", "id": "w07", "posture": "walk"}; optional "probs": {"stand": 0.1, ...};
watch t is in the watch's own clock. Optional motion fields: video "en": [east_m, north_m] (ground
position); watch "acc_lin": m/s^2 (linear acceleration magnitude, gravity removed) and "heading":
degrees clockwise from north (magnetometer). Out: one line per input video line, same t and track:
{"t": 12.0, "track": "v3", "watch": "w07" | null, "confidence": 0.93}.
The fusion is causal: a line's tag uses only the lines up to its own time step.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fusion.identity import DEFAULT_METHOD, METHODS

    p.add_argument("obs", metavar="OBS.jsonl", help="posture observations, JSON Lines sorted by t")
    p.add_argument("-o", "--output", metavar="TAGS.jsonl", required=True, help="where the tags go ('-' = stdout)")
    p.add_argument("--method", default=None, choices=list(METHODS),
                   help=f"fusion method (default: the configuration's fusion.method, else {DEFAULT_METHOD})")


class ObsError(ValueError):
    pass


def parse_line(text: str, lineno: int):
    """One input line as a VideoObs or WatchObs; ObsError naming the line otherwise."""
    from fusion.identity import VideoObs, WatchObs, check_posture
    from fusion.types import POSTURES

    where = f"line {lineno}"
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ObsError(f"{where}: not JSON ({e.msg})") from None
    if not isinstance(d, dict):
        raise ObsError(f"{where}: expected a JSON object")
    for key in ("t", "src", "id"):
        if key not in d:
            raise ObsError(f"{where}: missing '{key}'")
    t = d["t"]
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise ObsError(f"{where}: 't' must be a finite number of seconds")
    if not isinstance(d["id"], str) or not d["id"]:
        raise ObsError(f"{where}: 'id' must be a non-empty string")
    posture = d.get("posture", "unknown")
    probs = d.get("probs")
    if probs is not None:
        if not isinstance(probs, dict) or set(probs) - set(POSTURES):
            raise ObsError(f"{where}: 'probs' must map postures ({', '.join(POSTURES)}) to numbers")
        try:
            probs = tuple(float(probs.get(k, 0.0)) for k in POSTURES)
        except (TypeError, ValueError):
            raise ObsError(f"{where}: 'probs' values must be numbers") from None
    try:
        probs = check_posture(posture, probs)
    except ValueError as e:
        raise ObsError(f"{where}: {e}") from None

    def num(key):
        v = d.get(key)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ObsError(f"{where}: '{key}' must be a finite number")
        return float(v)

    if d["src"] == "video":
        en = d.get("en")
        if en is not None:
            if (not isinstance(en, list) or len(en) != 2
                    or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in en)):
                raise ObsError(f"{where}: 'en' must be [east_m, north_m]")
            en = (float(en[0]), float(en[1]))
        return VideoObs(float(t), d["id"], posture, probs, en)
    if d["src"] == "watch":
        return WatchObs(float(t), d["id"], posture, probs, num("acc_lin"), num("heading"))
    raise ObsError(f"{where}: 'src' must be 'video' or 'watch', got {d['src']!r}")


def _observations(lines):
    """The lines as observations, checked as they are read: the file's video lines in time order, each
    track at most once per time."""
    from fusion.identity import VideoObs

    last_video_t, seen = -math.inf, set()
    for lineno, text in enumerate(lines, 1):
        if not text.strip():
            continue
        o = parse_line(text, lineno)
        if isinstance(o, VideoObs):
            if o.t_s < last_video_t:
                raise ObsError(f"line {lineno}: video t={o.t_s} goes back in time (after {last_video_t}); "
                               "sort the file by t")
            if o.t_s != last_video_t:
                last_video_t, seen = o.t_s, set()
            if o.track_id in seen:
                raise ObsError(f"line {lineno}: track {o.track_id} appears twice at t={o.t_s}")
            seen.add(o.track_id)
        yield o


def fuse_lines(lines, method: str, out) -> int:
    """Run one matcher over the lines (fusion.steps: one step per video time); writes tags to `out`;
    returns the number of video lines."""
    from fusion.identity import make_matcher
    from fusion.steps import feed

    n_video = 0
    for step, tags in feed(make_matcher(method), _observations(lines)):
        for o in step.obs:
            tag = tags[o.track_id]
            out.write(json.dumps({"t": o.t_s, "track": o.track_id, "watch": tag.watch_id,
                                  "confidence": round(tag.confidence, 4)}) + "\n")
        n_video += len(step.obs)
    return n_video


def run(args: argparse.Namespace) -> int:
    from fusion.identity import DEFAULT_METHOD, METHODS

    method = args.method or (getattr(args, "cfg", None) or {}).get("fusion", {}).get("method", DEFAULT_METHOD)
    if method not in METHODS:
        print(f"gcs fuse: unknown fusion method '{method}' (valid: {', '.join(METHODS)})", file=sys.stderr)
        return 2
    src = Path(args.obs)
    if not src.is_file():
        print(f"gcs fuse: {src}: no such file", file=sys.stderr)
        return 2
    out_path = None if args.output == "-" else Path(args.output)
    tmp = out_path.with_suffix(out_path.suffix + ".part") if out_path else None
    try:
        with src.open() as f, (tmp.open("w") if tmp else open(sys.stdout.fileno(), "w", closefd=False)) as out:
            n = fuse_lines(f, method, out)
    except (ObsError, ValueError) as e:
        if tmp and tmp.exists():
            tmp.unlink()
        print(f"gcs fuse: {src}: {e}", file=sys.stderr)
        return 1
    if tmp:
        tmp.replace(out_path)
    print(f"gcs fuse: {n} video lines tagged with method {method}", file=sys.stderr)
    return 0
