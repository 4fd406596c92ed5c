"""Packaged scenes: the thesis's experiments (tables 3.1–3.3) and femgran's own.

Names: ``set1`` … ``set6`` (table 3.1, monodisperse), ``A1.1`` … ``A1.7``, ``A2.1`` … ``A2.7``,
``B1.1`` … ``B1.4``, ``B2.1`` … ``B2.4`` (tables 3.2–3.3, binary; the bare set names ``A1`` …
``B2`` are their experiment 4 and 1 bases), and ``sloped-set1``, ``unstructured-set1``.
An experiment is its set's TOML file with the table-3.3 values of ``experiments.toml`` applied.
"""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from femgran.scene import Scene, SceneError, apply_overrides, from_dict

__all__ = ["names", "raw", "get", "resolve", "DEFAULT"]

DEFAULT = "set1"

_EXPERIMENT = re.compile(r"^([AB][12])\.(\d+)$")


def _files() -> dict[str, Any]:
    root = resources.files(__name__)
    return {
        p.name[:-5]: p
        for p in root.iterdir()
        if p.name.endswith(".toml") and p.name != "experiments.toml"
    }


def _experiments() -> dict[str, dict[str, dict[str, float]]]:
    return tomllib.loads(resources.files(__name__).joinpath("experiments.toml").read_text())


def names() -> list[str]:
    """All packaged scene names, thesis order first."""
    files = _files()
    exps = _experiments()
    out = [f"set{i}" for i in range(1, 7) if f"set{i}" in files]
    for base in ("A1", "A2", "B1", "B2"):
        out += [f"{base}.{n}" for n in sorted(exps[base[0]], key=int)]
    out += sorted(n for n in files if not re.match(r"^(set\d|[AB][12])$", n))
    return out


def raw(name: str) -> dict[str, Any]:
    """The plain data of a packaged scene (before overrides and validation)."""
    files = _files()
    m = _EXPERIMENT.match(name)
    if m:
        base, number = m.groups()
        exp = _experiments()[base[0]].get(number)
        if exp is None or base not in files:
            raise SceneError([f"{name}: no such experiment; packaged scenes: {', '.join(names())}"])
        data = tomllib.loads(files[base].read_text())
        data["name"] = name
        data["description"] = (
            f"{data.get('description', base)}, experiment {number} of table 3.3"
            f" ({exp['percent_small']} % small)"
        )
        for key, value in exp.items():
            if key != "percent_small":
                data.setdefault("initial", {})[key] = value
        return data
    if name in files:
        return tomllib.loads(files[name].read_text())
    import difflib

    near = difflib.get_close_matches(name, names(), n=1)
    hint = f"; did you mean {near[0]}?" if near else ""
    raise SceneError([f"{name}: no packaged scene or file of that name{hint} (femgran list)"])


def get(name: str, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """A packaged scene, validated, with ``--set`` style overrides applied."""
    return from_dict(apply_overrides(raw(name), overrides), name)


def resolve(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """A packaged scene name or a TOML path, validated, with overrides applied."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        from femgran.scene import load

        return load(p, overrides)
    return get(str(name_or_path), overrides)
