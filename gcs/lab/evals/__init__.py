"""Package of `gcs eval NAME` members: one module each with add_arguments(parser) and run(args)."""


def unknown_method(command: str, methods: list[str]) -> bool:
    """Whether a name in `methods` is not a fusion method (fusion.identity.METHODS); if so, says which."""
    from fusion.identity import METHODS

    bad = [m for m in methods if m not in METHODS]
    if bad:
        print(f"{command}: unknown method '{bad[0]}' (valid: {', '.join(METHODS)})")
    return bool(bad)


def add_count_argument(p) -> None:
    """`--count shown|tagged`, for the evals that score tags against the truth."""
    p.add_argument("--count", choices=("shown", "tagged"), default="shown",
                   help="shown: a tentative tag counts as the watch it names (the page shows it with a "
                        "'?'); tagged: only tagged tags count, a tentative one is no watch (as gcs bench "
                        "demo counts)")


def tag_shares(tags, person_of, person_watch) -> tuple[float, float]:
    """(share of tags right, share of the watchless people's tags naming a watch; NaN without any):
    `tags` (t, track, watch, confidence), `person_of(t, track)` the person the track follows or None
    (a ghost), `person_watch` person -> watch or None; a tag is right when it names the person's watch,
    or none for a ghost or a watchless person."""
    ok = bare = given = 0
    for t, tr, w, _ in tags:
        person = person_of(t, tr)
        want = person_watch.get(person) if person is not None else None
        ok += w == want
        if person is not None and want is None:
            bare += 1
            given += w is not None
    return ok / max(len(tags), 1), given / bare if bare else float("nan")
