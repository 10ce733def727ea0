"""The study manifest: which sweeps of the record store play which role in the results document.

A YAML file (``results/study.yaml``) names, by their store names, the sweeps of the misalignment
grid, the robustness grid, the corruption suite and each ablation, in the order they are pooled
(the first finished job of a seed counts), and where the document goes. Paths in it are relative
to the manifest's own folder, so ``python -m fusionlab.analysis results --study results/study.yaml``
works from any working directory.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .ablation import ABLATIONS
from .rescore import RESAMPLES
from .store import Store, StoredSweep
from .suite import DEFAULT_BASELINE

ROLES = ("misalignment", "robustness", "suite")
KEYS = ("store", "out", "img_dir", "baseline", "bootstrap", *ROLES, "ablations")


@dataclass
class Study:
    """A parsed manifest: the store, each role's sweep names and the document's settings."""

    path: Path
    store: Store
    roles: dict[str, list[str]]
    ablations: dict[str, list[str]] = field(default_factory=dict)
    out: Path = Path("docs/results.md")
    img_dir: Path | None = None
    baseline: str = DEFAULT_BASELINE
    bootstrap: int = RESAMPLES

    @classmethod
    def read(cls, path: str | Path) -> Study:
        """The manifest at ``path``; ValueError naming the file and key for what is wrong,
        including a sweep the store does not hold."""
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise FileNotFoundError(f"study manifest {path}: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ValueError(f"study manifest {path} is not YAML: {' '.join(str(exc).split())}") from None
        if not isinstance(doc, Mapping):
            raise ValueError(f"study manifest {path}: the top level is not a mapping")
        unknown = [k for k in doc if k not in KEYS]
        if unknown:
            raise ValueError(f"study manifest {path}: unknown key {unknown[0]!r} (known: {', '.join(KEYS)})")
        here = path.parent
        store = Store(_near(here, _text(doc, "store", path, ".")))
        roles = {role: _names(doc.get(role), f"{role}", path) for role in ROLES}
        ablations_doc = doc.get("ablations") or {}
        if not isinstance(ablations_doc, Mapping):
            raise ValueError(f"study manifest {path}: 'ablations' must map an ablation's name to its sweeps")
        ablations = {str(k): _names(v, f"ablations.{k}", path) for k, v in ablations_doc.items()}
        unknown = [k for k in ablations if k not in ABLATIONS]
        if unknown:
            raise ValueError(f"study manifest {path}: ablations.{unknown[0]}: no such ablation "
                             f"(known: {', '.join(ABLATIONS)})")
        bootstrap = doc.get("bootstrap", RESAMPLES)
        if isinstance(bootstrap, bool) or not isinstance(bootstrap, int) or bootstrap < 0:
            raise ValueError(f"study manifest {path}: 'bootstrap' must be a count of resamples, got {bootstrap!r}")
        study = cls(path, store, roles, ablations, _near(here, _text(doc, "out", path, "../docs/results.md")),
                    _near(here, doc["img_dir"]) if doc.get("img_dir") else None,
                    _text(doc, "baseline", path, DEFAULT_BASELINE), bootstrap)
        known = set(store.names())
        for key, names in study.named():
            for name in names:
                if name not in known:
                    raise ValueError(f"study manifest {path}: {key}: no sweep {name!r} in the record "
                                     f"store {store.root} (add it: python -m fusionlab.analysis store add)")
        return study

    def named(self) -> list[tuple[str, list[str]]]:
        """(key, sweep names) of every role and ablation, in the manifest's order."""
        return [(r, self.roles[r]) for r in ROLES] + [(f"ablations.{k}", v) for k, v in self.ablations.items()]

    def refs(self, role: str) -> list[StoredSweep]:
        return [StoredSweep(self.store, n) for n in self.roles[role]]

    def ablation_refs(self) -> dict[str, list[StoredSweep]]:
        return {k: [StoredSweep(self.store, n) for n in v] for k, v in self.ablations.items()}

    def sweeps(self) -> list[str]:
        """Every sweep the study names, once each, in the manifest's order."""
        return list(dict.fromkeys(n for _, names in self.named() for n in names))


def _near(here: Path, relative: str) -> Path:
    """A manifest's path, relative to its folder, without the ``..`` (for the messages)."""
    return Path(os.path.normpath(here / relative))


def _text(doc: Mapping, key: str, path: Path, default: str) -> str:
    value = doc.get(key, default)
    if not isinstance(value, str) or not value:
        raise ValueError(f"study manifest {path}: {key!r} must be a non-empty string, got {value!r}")
    return value


def _names(value: Any, key: str, path: Path) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"study manifest {path}: {key!r} must be a list of sweep names")
    return list(value)



def glance(study: Study) -> str:
    """The README's results at a glance (``table.glance_markdown``) from the study's misalignment
    grid: the nine methods at clean, rot3 and trans100."""
    from .claims import load_grid
    from .table import glance_markdown

    grid = load_grid("misalignment", study.refs("misalignment"))
    if grid is None or grid.table is None:
        raise ValueError(f"study manifest {study.path}: its misalignment grid holds no job")
    return glance_markdown(grid.table)
