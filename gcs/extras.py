"""Which optional extra provides which import, so a command run without it says how to get it."""
from __future__ import annotations

EXTRA_OF_MODULE = {
    "torch": "train", "onnx": "train",
    "sklearn": "lab", "dtaidistance": "lab", "playwright": "lab",
    "pytest": "test", "hypothesis": "test",
}


def missing_extra_message(command: str, e: ModuleNotFoundError) -> str | None:
    """A one-line hint when `e` is a module one of aerotag's extras installs; None otherwise."""
    top = (e.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(top)
    if extra is None:
        return None
    return (f"gcs {command}: needs {top}, from the '{extra}' extra: pip install 'aerotag[{extra}]' "
            f"(in a checkout: make test installs every extra)")
