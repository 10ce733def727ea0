"""What the reports show about a fusion step, a training variant and a corruption.

Each comes from the config node the job record holds (``config.fusion`` etc.), else from
``conf/<group>/<name>.yaml`` (records written before the labels lived in the configs), else the
bare name. A method is a structured key (``Method``); its label is made only when rendering.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from ..train.cache import STREAMS
from ..utils import CONFIG_DIR

CLEAN = "none"
"""The clean column: the corruption every other is compared with."""

UNORDERED = 10**6
"""Rank of a step or family whose config gives no order: after every one that does."""

OTHER = "other"
"""The family of a corruption no config describes; its column group comes last."""
OTHER_FAMILY = {"title": "Other corruptions", "tex": "Other"}

NO_AUGMENT = ("none", "None", "null")


@dataclass(frozen=True)
class Method:
    """A table row: a fusion step, a training variant and any other override that split the jobs."""

    fusion: str
    augment: str = "none"
    tags: tuple[str, ...] = ()
    """``data/backbone`` when those vary, then ``key=value`` of each varying override."""

    @property
    def augmented(self) -> bool:
        return self.augment not in NO_AUGMENT

    @property
    def single_sensor(self) -> bool:
        """A reference stream (lidar_only, camera_only), not a fusion step."""
        return self.fusion in STREAMS


@cache
def conf_node(group: str, name: str) -> dict:
    """``conf/<group>/<name>.yaml`` as a dict, {} when there is none (or it is unreadable)."""
    path = Path(CONFIG_DIR) / group / f"{name}.yaml"
    try:
        node = yaml.safe_load(path.read_text()) if path.is_file() else {}
    except (OSError, yaml.YAMLError):
        node = {}
    return node if isinstance(node, dict) else {}


def _pick(group: str, name: str, node: Any, keys: Iterable[str]) -> dict[str, Any]:
    own = dict(node) if isinstance(node, Mapping) and node.get("name") == name else {}
    conf = conf_node(group, name)
    return {k: own.get(k, conf.get(k)) for k in keys}


def fusion_info(name: Any, node: Mapping | None = None) -> dict[str, Any]:
    """A fusion step's ``label``, ``description`` and ``order``."""
    name = str(name if name is not None else "?")
    pick = _pick("fusion", name, node, ("label", "description", "order"))
    return {
        "label": str(pick["label"]) if pick["label"] is not None else name,
        "description": str(pick["description"] or ""),
        "order": int(pick["order"]) if isinstance(pick["order"], int) else UNORDERED,
    }


def augment_label(name: Any, node: Mapping | None = None) -> str:
    """A training variant's short label in method labels (``last_epoch_noise`` -> ``aug``)."""
    name = str(name)
    label = _pick("augment", name, node, ("label",))["label"]
    return name if label is None else str(label)


def corruption_info(name: Any, node: Mapping | None = None) -> dict[str, Any]:
    """A corruption's column: ``label`` (Markdown), ``tex``, ``tick``, ``severity``, ``clean_tick``
    and its family (``family``, ``family_title``, ``family_tex``, ``family_order``)."""
    name = str(name)
    keys = ("label", "tex", "tick", "family", "severity", "clean_tick", "family_title",
            "family_tex", "family_order")
    pick = _pick("corruption", name, node, keys)
    family = str(pick["family"] or ("clean" if name == CLEAN else OTHER))
    fallback = OTHER_FAMILY if family == OTHER else {"title": family, "tex": tex_escape(family)}
    order = pick["family_order"]
    return {
        "label": None if pick["label"] is None else str(pick["label"]),
        "tex": tex_escape(name) if pick["tex"] is None else str(pick["tex"]),
        "tick": name if pick["tick"] is None else str(pick["tick"]),
        "family": family,
        "severity": pick["severity"] if isinstance(pick["severity"], int) else None,
        "clean_tick": "none" if pick["clean_tick"] is None else str(pick["clean_tick"]),
        "family_title": str(pick["family_title"] or fallback["title"]),
        "family_tex": str(pick["family_tex"] or fallback["tex"]),
        "family_order": order if isinstance(order, int) else UNORDERED + (family == OTHER),
    }


def corruption_order(names: Iterable[str], info: Mapping[str, dict] | None = None) -> list[str]:
    """By family (``family_order``, then name) and severity; ``info`` maps a name to its
    ``corruption_info`` from the job records, other names are looked up."""
    infos = {n: (info or {}).get(n) or corruption_info(n) for n in set(names)}

    def key(name: str) -> tuple:
        i = infos[name]
        return (i["family_order"], i["family"], UNORDERED if i["severity"] is None else i["severity"], name)

    return sorted(infos, key=key)


def family_members(family: str) -> list[str]:
    """The corruptions of ``family`` that conf/corruption/ defines, in column order."""
    names = [p.stem for p in (Path(CONFIG_DIR) / "corruption").glob("*.yaml")]
    return [n for n in corruption_order(names) if corruption_info(n)["family"] == family]


def method_label(method: Method, config: Mapping | None = None) -> str:
    """``ours``, ``ours + aug``, ``ours [schedule.lr=0.01]``: labels from the record's ``config``."""
    config = config or {}
    label = fusion_info(method.fusion, config.get("fusion"))["label"]
    if method.augmented:
        label += f" + {augment_label(method.augment, config.get('augment'))}"
    if method.tags:
        label += " [" + ", ".join(method.tags) + "]"
    return label


def method_order(method: Method, config: Mapping | None = None) -> tuple:
    """Table order: the step's ``order``, then the plain row before its variants."""
    rank = fusion_info(method.fusion, (config or {}).get("fusion"))["order"]
    return (rank, method.fusion, method.augmented, method.augment, method.tags)


_TEX_ESCAPE = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
}


def tex_escape(text: str) -> str:
    """Escape LaTeX specials (method names such as ``conv_se`` carry underscores)."""
    return "".join(_TEX_ESCAPE.get(ch, ch) for ch in str(text))
