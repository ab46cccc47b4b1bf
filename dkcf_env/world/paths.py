"""Where the package's data files are, installed or run from a source checkout."""

from __future__ import annotations

from pathlib import Path


def asset_path(name: str) -> Path:
    """Absolute path of the MJCF part ``name`` (e.g. ``"robot.xml"``) shipped in ``assets/``.

    An installed distribution carries the files as the package ``dkcf_env.assets``; a source
    checkout used without installing has them in the top-level ``assets/`` folder.
    Raises FileNotFoundError naming the file when it is in neither place.
    """
    candidates = []
    try:
        from importlib.resources import files

        candidates.append(Path(str(files("dkcf_env.assets") / name)))
    except ModuleNotFoundError:
        pass
    candidates.append(Path(__file__).resolve().parent.parent / "assets" / name)
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"asset {name!r} not found in {[str(c) for c in candidates]}")
