"""One-line refusals for the command-line entries besides the main one (``fusionlab.preview``,
``fusionlab.export``): a bad setting or input says what it refused, naming the key or file, as
``python -m fusionlab`` does, instead of a Python traceback."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException


def missing_keys(node, prefix: str = "") -> list[str]:
    """Dotted keys whose value is still ``???`` (without resolving anything)."""
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return []
    out = []
    for k, v in items:
        key = f"{prefix}{k}"
        out += [key] if v == "???" else missing_keys(v, key + ".")
    return out


def require_values(cfg) -> None:
    """ValueError naming the first key the command line must give (``???`` in the config)."""
    missing = missing_keys(OmegaConf.to_container(cfg, resolve=False))
    if missing:
        raise ValueError(f"{missing[0]} is required and has no value: add {missing[0]}=...")


def one_line(err: BaseException) -> str:
    """What an error refused, on one line: Hydra's ``Error in call to target`` wrapper dropped
    for the reader's own error, OmegaConf's key named."""
    from hydra.errors import InstantiationException

    while isinstance(err, InstantiationException) and err.__cause__ is not None:
        err = err.__cause__
    if isinstance(err, OmegaConfBaseException):
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        key = getattr(err, "full_key", None)
        return f"{first} ({key})" if key and key not in first else first
    text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
    if isinstance(err, KeyError) and len(err.args) == 1:
        text = str(err.args[0])
    return text or type(err).__name__


@contextmanager
def refused_in_one_line(prog: str) -> Iterator[None]:
    """Bad settings and inputs (ValueError, KeyError, OSError, config errors) end the command with
    ``prog: <what was refused>`` and status 1; anything else (a bug) keeps its traceback."""
    from hydra.errors import InstantiationException

    try:
        yield
    except (ValueError, KeyError, OSError, OmegaConfBaseException, InstantiationException) as err:
        raise SystemExit(f"{prog}: {one_line(err)}") from None
