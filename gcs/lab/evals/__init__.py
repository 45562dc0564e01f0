"""Package of `gcs eval NAME` members: one module each with add_arguments(parser) and run(args)."""


def unknown_method(command: str, methods: list[str]) -> bool:
    """Whether a name in `methods` is not a fusion method (fusion.identity.METHODS); if so, says which."""
    from fusion.identity import METHODS

    bad = [m for m in methods if m not in METHODS]
    if bad:
        print(f"{command}: unknown method '{bad[0]}' (valid: {', '.join(METHODS)})")
    return bool(bad)
