"""Scene description files (TOML): which models make the environment, lights, effector, avatar, cameras.

A clinic swaps the virtual environment (the lab, a workplace, a public space;
thesis §2.4.2) by writing one of these files, no code.  Positions are lab
world (Z up, metres), angles degrees, paths relative to the file.  Every key
is checked: an unknown key or a wrong type is a FormatError naming the file.
The default lab is ``assets/scenes/lab.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tracking.tomlfile import read_toml
from tracking.errors import FormatError

DEFAULT_SCENE_FILE = Path(__file__).resolve().parent.parent / "assets" / "scenes" / "lab.toml"


@dataclass(frozen=True)
class ModelEntry:
    name: str
    file: Path
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    #: effector only: cable attachment points in the effector frame, metres (one per winch, same order)
    anchors: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class CablesEntry:
    """The cable robot's cables, drawn from each winch to its anchor on the effector."""

    winches: tuple[tuple[float, float, float], ...]
    radius: float = 0.003
    color: tuple[float, float, float] = (0.1, 0.1, 0.1)


@dataclass(frozen=True)
class LightEntry:
    name: str = "sun"
    direction: tuple[float, float, float] = (-0.4, -0.3, -1.0)
    color: tuple[float, float, float] = (1.0, 0.97, 0.92)
    intensity: float = 0.85
    shadow_extent: float = 0.0


@dataclass(frozen=True)
class CameraEntry:
    name: str
    position: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float = 55.0


@dataclass(frozen=True)
class SceneDescription:
    """A parsed scene description file."""

    name: str
    source: Path
    ambient: tuple[float, float, float] = (0.4, 0.4, 0.43)
    background: tuple[float, float, float] = (0.6, 0.66, 0.72)
    models: tuple[ModelEntry, ...] = ()
    lights: tuple[LightEntry, ...] = ()
    effector: ModelEntry | None = None
    avatar: Path | None = None
    cameras: tuple[CameraEntry, ...] = field(default_factory=tuple)
    cables: CablesEntry | None = None


class _Points:
    """Marker type for ``_check``: an array of [x, y, z] points."""


def _check(table: dict, allowed: dict[str, type], where: str, required: tuple[str, ...] = ()) -> dict:
    if not isinstance(table, dict):
        raise FormatError(f"{where} must be a table")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise FormatError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(allowed))})")
    for key in required:
        if key not in table:
            raise FormatError(f"{where}: missing key {key!r}")
    out = {}
    for key, value in table.items():
        kind = allowed[key]
        if kind is tuple:
            if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                raise FormatError(f"{where}.{key} must be an array of 3 numbers, got {value!r}")
            value = tuple(float(v) for v in value)
        elif kind is _Points:
            if not (isinstance(value, list) and all(isinstance(p, list) and len(p) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                                        for v in p) for p in value)):
                raise FormatError(f"{where}.{key} must be an array of [x, y, z] points, got {value!r}")
            value = tuple(tuple(float(v) for v in p) for p in value)
        elif kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise FormatError(f"{where}.{key} must be a number, got {value!r}")
            value = float(value)
        elif not isinstance(value, kind):
            raise FormatError(f"{where}.{key} must be a {kind.__name__}, got {value!r}")
        out[key] = value
    return out


def _model(table: dict, base: Path, where: str, effector: bool = False) -> ModelEntry:
    keys = {"name": str, "file": str, "position": tuple, "yaw_deg": float}
    if effector:
        keys["anchors"] = _Points
    t = _check(table, keys, where, ("name", "file"))
    path = (base / t.pop("file")).resolve()
    if not path.exists():
        raise FormatError(f"{where}: model file {path} does not exist")
    return ModelEntry(file=path, **t)


def load_description(path: str | Path = DEFAULT_SCENE_FILE) -> SceneDescription:
    """Parse a scene description file; raises FormatError naming the file and key on any problem."""
    path = Path(path).resolve()
    doc = read_toml(path, FormatError, "scene description")
    where = str(path)
    _check(doc, {"scene": dict, "light": list, "model": list, "effector": dict, "avatar": dict, "camera": list, "cables": dict}, where)
    base = path.parent
    head = _check(doc.get("scene", {}), {"name": str, "ambient": tuple, "background": tuple}, f"{where}: [scene]")
    models = tuple(_model(m, base, f"{where}: [[model]] {i}") for i, m in enumerate(doc.get("model", [])))
    lights = tuple(LightEntry(**_check(t, {"name": str, "direction": tuple, "color": tuple, "intensity": float, "shadow_extent": float},
                                       f"{where}: [[light]] {i}")) for i, t in enumerate(doc.get("light", [])))
    cameras = tuple(CameraEntry(**_check(t, {"name": str, "position": tuple, "target": tuple, "fov_deg": float},
                                         f"{where}: [[camera]] {i}", ("name", "position", "target")))
                    for i, t in enumerate(doc.get("camera", [])))
    effector = _model(doc["effector"], base, f"{where}: [effector]", effector=True) if "effector" in doc else None
    cables = None
    if "cables" in doc:
        c = _check(doc["cables"], {"winches": _Points, "radius": float, "color": tuple}, f"{where}: [cables]", ("winches",))
        cables = CablesEntry(**c)
        if effector is None or len(effector.anchors) != len(cables.winches):
            raise FormatError(f"{where}: [cables] needs an [effector] with one anchor per winch ({len(cables.winches)})")
    avatar = None
    if "avatar" in doc:
        a = _check(doc["avatar"], {"file": str}, f"{where}: [avatar]", ("file",))
        avatar = (base / a["file"]).resolve()
        if not avatar.exists():
            raise FormatError(f"{where}: [avatar] file {avatar} does not exist")
    return SceneDescription(name=head.get("name", path.stem), source=path, ambient=head.get("ambient", (0.4, 0.4, 0.43)),
                            background=head.get("background", (0.6, 0.66, 0.72)), models=models, lights=lights,
                            effector=effector, avatar=avatar, cameras=cameras, cables=cables)
