"""Config nodes -> validated ``Corruption`` / ``Augmentation`` objects (picklable, for workers).

Schema of a ``corruption`` node (every preset file has all keys, so any magnitude can be
overridden on the command line)::

    name: rot3
    misalign: {trans: 0.0, rot: 3.0, space: metric}   # trans in m, rot in degrees
    beams: {keep: null, sensor: hdl32e_elevation}       # keep: beam count or null
    points: {keep: null}                                # fraction in (0, 1] or null
    severity: 2                                         # 1 | 2 | 3: picks each effect's ladder step
    effects: {fog: {fn: fusionlab.corrupt.weather.fog, ladder: {alpha: [...]}, params: {...}}}

Schema of an ``augment`` node::

    name: last_epoch_noise
    epochs: 1                     # how many final training epochs get the noise (0 = off)
    misalign: {trans: 0.1, rot: 1.0, space: metric}
    purpose: misalign             # seed tag; 'misalign' = the same draws as the evaluation
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

from ..data.sample import Sample
from .family import Effect, build_effect, check_severity
from .lidar import BEAM_TABLES, reduce_points, remove_beams
from .misalignment import SPACES, misalign

CORRUPTION_KEYS = {"name", "misalign", "beams", "points", "effects"}
LABEL_KEYS = {"label", "tex", "tick", "family", "severity", "clean_tick", "family_title", "family_tex",
              "family_order"}
"""Keys of a corruption node that only the reports read (how its column is named and placed)."""
MISALIGN_KEYS = {"trans", "rot", "space"}
BEAMS_KEYS = {"keep", "sensor"}
POINTS_KEYS = {"keep"}
AUGMENT_KEYS = {"name", "epochs", "misalign", "purpose", "label", "lr"}


def _plain(cfg: Any, where: str) -> dict:
    """A plain dict from a DictConfig / mapping / None (None = every part off)."""
    if cfg is None:
        return {}
    try:
        from omegaconf import DictConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf comes with hydra
        DictConfig = ()  # noqa: N806
    if DictConfig and isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(cfg).__name__}")
    return dict(cfg)


def _section(cfg: dict, key: str, allowed: set[str], where: str) -> dict:
    sec = cfg.get(key)
    path = f"{where}.{key}"
    sec = _plain(sec, path)
    unknown = sorted(set(sec) - allowed)
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(f'{path}.{u}' for u in unknown)} "
                         f"(allowed: {sorted(allowed)})")
    return sec


def _check_keys(cfg: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(cfg) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(f'{where}.{u}' for u in unknown)} "
                         f"(allowed: {sorted(allowed)})")


def _magnitude(value: Any, path: str) -> float:
    if value is None:
        return 0.0
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{path}: expected a number, got {value!r}")
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{path}: must be a finite magnitude >= 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class MisalignSpec:
    trans: float
    rot: float
    space: str = "metric"
    purpose: str = "misalign"

    @property
    def is_identity(self) -> bool:
        return self.trans == 0 and self.rot == 0


def _misalign_spec(cfg: dict, where: str, purpose: str) -> MisalignSpec:
    sec = _section(cfg, "misalign", MISALIGN_KEYS, where)
    path = f"{where}.misalign"
    space = sec.get("space", "metric")
    if space not in SPACES:
        raise ValueError(f"{path}.space: unknown space {space!r} (allowed: {list(SPACES)})")
    return MisalignSpec(_magnitude(sec.get("trans"), f"{path}.trans"),
                        _magnitude(sec.get("rot"), f"{path}.rot"), space, purpose)


@dataclass(frozen=True)
class Corruption:
    """A composed corruption ``Sample -> Sample``: families that replace whole frames (temporal
    misalignment), then beams, points, the other families in config order, then misalignment.

    Draws depend only on the sample key and the purpose tags, so the same object gives the same
    result in any process, worker or order, for every fusion step. ``frames`` (an object with
    ``previous(key) -> Sample | None``, e.g. the job's ``SampleCache``) serves the families that
    need the previous keyframe; see :meth:`with_frames`. A corruption with families is a
    :class:`FamilyCorruption`; the plain presets keep exactly these five fields, so what a model
    cache key reads of an augmentation (``asdict``) did not change with the families.
    """

    name: str = "none"
    misalign: MisalignSpec = MisalignSpec(0.0, 0.0)
    beams: int | None = None
    sensor: str = "hdl32e_elevation"
    points: float | None = None
    effects = ()          # class attributes here, fields of FamilyCorruption
    severity = None
    frames = None

    @property
    def is_identity(self) -> bool:
        return (self.beams is None and self.points is None and self.misalign.is_identity
                and not self.effects)

    def _touches(self, sensor: str) -> bool:
        return any(sensor in e.info.sensors for e in self.effects)

    @property
    def touches_lidar(self) -> bool:
        return self.beams is not None or self.points is not None or self._touches("lidar")

    @property
    def touches_camera(self) -> bool:
        return self._touches("camera")

    @property
    def touches_calibration(self) -> bool:
        return not self.misalign.is_identity or self._touches("calibration")

    @property
    def needs_previous(self) -> bool:
        return any(e.info.needs_previous for e in self.effects)

    def with_frames(self, frames) -> Corruption:
        """This corruption with a source of previous keyframes (``frames.previous(key)``)."""
        return dataclasses.replace(self, frames=frames) if self.effects else self

    def __call__(self, sample: Sample) -> Sample:
        for effect in self.effects:
            if effect.info.needs_previous:
                if self.frames is None:
                    raise ValueError(f"corruption.effects.{effect.name} needs the previous keyframe: "
                                     f"build the corruption with_frames(sample cache)")
                sample = effect(sample, self.frames.previous(sample.key))
        if self.beams is not None:
            sample = remove_beams(sample, self.beams, self.sensor)
        if self.points is not None:
            sample = reduce_points(sample, self.points)
        for effect in self.effects:
            if not effect.info.needs_previous:
                sample = effect(sample)
        m = self.misalign
        if not m.is_identity:
            sample = misalign(sample, m.trans, m.rot, m.space, m.purpose)
        return sample

    def describe(self) -> dict:
        """The resolved settings, for metrics.json."""
        return {
            "name": self.name,
            "misalign": {"trans": self.misalign.trans, "rot": self.misalign.rot,
                         "space": self.misalign.space, "purpose": self.misalign.purpose},
            "beams": {"keep": self.beams, "sensor": self.sensor},
            "points": {"keep": self.points},
            "severity": self.severity,
            "effects": {e.name: e.describe() for e in self.effects},
        }


@dataclass(frozen=True)
class FamilyCorruption(Corruption):
    """A Corruption with families (``effects``) at one ``severity``, and its previous keyframes."""

    effects: tuple[Effect, ...] = ()
    severity: int | None = None
    frames: Any = None


def validate_corruption(cfg: Any, where: str = "corruption") -> Corruption:
    """Check a ``corruption`` node and return the Corruption it describes.

    Raises ValueError naming the key for unknown keys, negative magnitudes, unknown spaces or
    beam tables, beam counts the table has no setting for, and fractions outside (0, 1].
    """
    cfg = _plain(cfg, where)
    _check_keys(cfg, CORRUPTION_KEYS | LABEL_KEYS, where)
    name = cfg.get("name", "custom")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}.name: expected a non-empty string, got {name!r}")
    spec = _misalign_spec(cfg, where, "misalign")

    beams_sec = _section(cfg, "beams", BEAMS_KEYS, where)
    sensor = beams_sec.get("sensor", "hdl32e_elevation")
    keep = beams_sec.get("keep")
    if sensor is not None and sensor not in BEAM_TABLES:
        raise ValueError(f"{where}.beams.sensor: unknown beam table {sensor!r} "
                         f"(known: {sorted(BEAM_TABLES)})")
    if keep is not None:
        if isinstance(keep, bool) or not isinstance(keep, numbers.Integral):
            raise ValueError(f"{where}.beams.keep: expected a beam count (int) or null, got {keep!r}")
        if keep < 0:
            raise ValueError(f"{where}.beams.keep: must be >= 0, got {keep}")
        if sensor is None:
            raise ValueError(f"{where}.beams.keep: {keep} beams needs a beam table "
                             f"({where}.beams.sensor is null; known: {sorted(BEAM_TABLES)})")
        counts = BEAM_TABLES[sensor].counts()
        if keep not in counts:
            raise ValueError(f"{where}.beams.keep: table {sensor!r} has no {keep}-beam setting "
                             f"(allowed: {counts})")

    points_sec = _section(cfg, "points", POINTS_KEYS, where)
    frac = points_sec.get("keep")
    if frac is not None:
        if isinstance(frac, bool) or not isinstance(frac, numbers.Real) or not math.isfinite(frac):
            raise ValueError(f"{where}.points.keep: expected a fraction in (0, 1], got {frac!r}")
        if not 0 < frac <= 1:
            raise ValueError(f"{where}.points.keep: fraction must be in (0, 1], got {frac!r}")
        frac = float(frac)
    effects_node = _plain(cfg.get("effects"), f"{where}.effects")
    severity = None
    if effects_node:
        severity = check_severity(cfg.get("severity", 2), f"{where}.severity")
    effects = tuple(build_effect(str(n), _plain(node, f"{where}.effects.{n}"), severity,
                                 f"{where}.effects.{n}") for n, node in effects_node.items())
    common = dict(name=name, misalign=spec, beams=None if keep is None else int(keep),
                  sensor=sensor or "hdl32e_elevation", points=frac)
    if not effects:
        return Corruption(**common)
    return FamilyCorruption(**common, effects=effects, severity=severity)


def build_corruption(cfg: Any) -> Corruption:
    """The Corruption for a ``corruption`` config node (DictConfig or dict; None = identity)."""
    return validate_corruption(cfg)


@dataclass(frozen=True)
class Augmentation:
    """Misalignment noise on the training samples of the last ``epochs`` epochs.

    ``corruption`` is the noise itself (a misalignment-only Corruption whose purpose tag is the
    config's ``purpose``: with 'misalign' every training sample gets exactly the draws the
    evaluation would make for it, as in the authors' code). ``lr``: the learning rate of the noisy
    epochs in place of the schedule's (None: the schedule's, the paper's protocol).
    """

    name: str
    epochs: int
    corruption: Corruption
    lr: float | None = None

    @property
    def is_identity(self) -> bool:
        return self.epochs == 0 or self.corruption.is_identity

    def active(self, epoch: int, max_epochs: int) -> bool:
        """Whether 0-based ``epoch`` of a ``max_epochs`` run gets the noise."""
        return not self.is_identity and epoch >= max_epochs - self.epochs

    def __call__(self, sample: Sample) -> Sample:
        return self.corruption(sample)


def validate_augment(cfg: Any, where: str = "augment") -> Augmentation:
    """Check an ``augment`` node and return its Augmentation (ValueError names the bad key)."""
    cfg = _plain(cfg, where)
    _check_keys(cfg, AUGMENT_KEYS, where)
    name = cfg.get("name", "custom")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}.name: expected a non-empty string, got {name!r}")
    epochs = cfg.get("epochs", 0)
    if isinstance(epochs, bool) or not isinstance(epochs, numbers.Integral) or epochs < 0:
        raise ValueError(f"{where}.epochs: expected an integer >= 0, got {epochs!r}")
    purpose = cfg.get("purpose", "misalign")
    if not isinstance(purpose, str) or not purpose:
        raise ValueError(f"{where}.purpose: expected a non-empty string, got {purpose!r}")
    lr = cfg.get("lr")
    if lr is not None and (isinstance(lr, bool) or not isinstance(lr, numbers.Real) or not lr > 0):
        raise ValueError(f"{where}.lr: expected null or a learning rate > 0, got {lr!r}")
    spec = _misalign_spec(cfg, where, purpose)
    return Augmentation(name, int(epochs), Corruption(name=f"augment:{name}", misalign=spec),
                        None if lr is None else float(lr))


def build_augment(cfg: Any) -> Augmentation:
    """The Augmentation for an ``augment`` config node (None = no augmentation)."""
    return validate_augment(cfg)
