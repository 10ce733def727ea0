"""On-disk sample cache: ``cache_dir/<reader.fingerprint()>/<key>.npz``, built once, loaded after.

The fingerprint covers everything that determines a sample, so a changed data config writes a
new folder instead of reusing stale files. Files are written atomically (temporary file, then
``os.replace``), so parallel workers and interrupted runs never leave half a file under a final
name; a file that cannot be read anyway is rebuilt with a warning naming it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import tempfile
import threading
import warnings
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..utils import ProgressBar, die_with_parent
from .sample import Boxes, Sample, Sweep

FORMAT_VERSION = 1
_BOX_FIELDS = ("center", "size", "yaw", "velocity", "label", "attribute", "num_pts")


def sample_to_arrays(sample: Sample) -> dict[str, np.ndarray]:
    """Flat dict of arrays (no pickled objects) holding a sample exactly."""
    out = {
        "format": np.array(FORMAT_VERSION),
        "key": np.array(sample.key),
        "images": sample.images,
        "K": sample.K,
        "lidar2cam": sample.lidar2cam,
        "n_sweeps": np.array(len(sample.sweeps)),
        "applied": np.array(json.dumps(sample.applied, sort_keys=True)),
    }
    for i, sw in enumerate(sample.sweeps):
        out[f"sweep{i}_points"] = sw.points
        out[f"sweep{i}_sensor2key"] = sw.sensor2key
        out[f"sweep{i}_dt"] = np.array(sw.dt, np.float64)
    for name in _BOX_FIELDS:
        out[f"boxes_{name}"] = getattr(sample.boxes, name)
    if sample.depth is not None:
        out["depth"] = sample.depth
    return out


def sample_from_arrays(a) -> Sample:
    """Inverse of ``sample_to_arrays`` (``a``: a mapping such as an open ``np.load`` file)."""
    if int(a["format"]) != FORMAT_VERSION:
        raise ValueError(f"cache format {int(a['format'])} is not {FORMAT_VERSION}")
    sweeps = tuple(
        Sweep(
            points=a[f"sweep{i}_points"],
            sensor2key=a[f"sweep{i}_sensor2key"],
            dt=float(a[f"sweep{i}_dt"]),
        )
        for i in range(int(a["n_sweeps"]))
    )
    boxes = Boxes(**{name: a[f"boxes_{name}"] for name in _BOX_FIELDS})
    return Sample(
        key=str(a["key"]),
        sweeps=sweeps,
        images=a["images"],
        K=a["K"],
        lidar2cam=a["lidar2cam"],
        boxes=boxes,
        applied=json.loads(str(a["applied"])),
        depth=a["depth"] if "depth" in a else None,
    )


def has_sequences(reader) -> bool:
    """Whether a reader (or reader class) knows each keyframe's previous one (``previous_key``)."""
    return callable(getattr(reader, "previous_key", None))


class SampleCache:
    """``get(key)`` loads a reader's sample from disk, building and writing it on a miss.

    Picklable (the reader and the folder are plain attributes), so DataLoader workers and
    ``prepare``'s processes each open files themselves. ``compress`` trades disk space for a
    little load time (zlib; images compress well, float points hardly).
    """

    def __init__(self, reader, cache_dir: str | os.PathLike, compress: bool = False):
        self.reader = reader
        self.cache_dir = Path(cache_dir)
        self.compress = bool(compress)
        self.root = self.cache_dir / str(reader.fingerprint())

    def path(self, key: str) -> Path:
        if not isinstance(key, str) or not key or "/" in key or "\\" in key or key.startswith("."):
            raise ValueError(f"sample key {key!r} cannot name a cache file")
        return self.root / f"{key}.npz"

    def get(self, key: str) -> Sample:
        """The sample of ``key``: from its cache file, else built by the reader and written."""
        path = self.path(key)
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as f:
                    sample = sample_from_arrays(f)
                if sample.key != key:
                    raise ValueError(f"holds sample {sample.key!r}, not {key!r}")
                return sample
            except Exception as err:  # noqa: BLE001 - any unreadable file is rebuilt
                warnings.warn(
                    f"sample cache: unreadable file {path} ({type(err).__name__}: {err}); rebuilding it",
                    RuntimeWarning,
                    stacklevel=2,
                )
        sample = self.reader.load(key)
        self._write(path, sample)
        return sample

    def previous(self, key: str) -> Sample | None:
        """The previous keyframe of ``key`` (cached like any sample), None where the reader has
        none (a scene's first sample); ValueError for a reader without sequences."""
        if not has_sequences(self.reader):
            raise ValueError(f"{type(self.reader).__name__} has no sequences: it cannot give the "
                             f"previous keyframe of {key!r}")
        prev = self.reader.previous_key(key)
        return None if prev is None else self.get(prev)

    def _write(self, path: Path, sample: Sample) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise _unwritable(path.parent, err) from None
        self._write_meta()
        # the archive is built in memory, so a full disk fails one plain write (named below), not a
        # ZipFile that complains again when it is collected
        buf = io.BytesIO()
        (np.savez_compressed if self.compress else np.savez)(buf, **sample_to_arrays(sample))
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
        except OSError as err:
            raise _unwritable(path.parent, err) from None
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(buf.getbuffer())
            os.chmod(tmp, 0o644)  # mkstemp makes it private; cache files are shared
            os.replace(tmp, path)
        except OSError as err:
            Path(tmp).unlink(missing_ok=True)
            raise _unwritable(path.parent, err) from None
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def _write_meta(self) -> None:
        """``reader.json`` next to the samples: what the fingerprint stands for (best effort)."""
        meta = self.root / "reader.json"
        describe = getattr(self.reader, "describe", None)
        if meta.exists() or describe is None:
            return
        try:
            fd, tmp = tempfile.mkstemp(prefix=".reader.", suffix=".tmp", dir=self.root)
        except OSError:
            return  # the sample's own write says why
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(
                    {
                        "reader": type(self.reader).__qualname__,
                        "fingerprint": self.reader.fingerprint(),
                        "params": describe(),
                    },
                    f,
                    indent=1,
                    sort_keys=True,
                    default=str,
                )
            os.chmod(tmp, 0o644)
            os.replace(tmp, meta)
        except OSError:
            Path(tmp).unlink(missing_ok=True)

    def prepare(self, keys, workers: int = 0, progress: bool = True) -> int:
        """Build every missing sample of ``keys`` (in ``workers`` processes; 0 or 1 = here).

        Returns the number of samples built. Shows a progress bar unless ``progress`` is False.
        """
        missing = [k for k in keys if not self.path(k).exists()]
        if not missing:
            return 0
        bar = ProgressBar(len(missing), f"building {len(missing)} samples", progress)
        if workers <= 1 or len(missing) == 1:
            for k in missing:
                self.get(k)
                bar.advance()
        else:
            # spawn: workers must not inherit torch/OpenMP thread state from the parent
            with ProcessPoolExecutor(
                max_workers=int(workers), mp_context=get_context("spawn"),
                initializer=die_with_parent, initargs=(os.getpid(),),
            ) as pool:
                chunk = max(1, min(16, len(missing) // (4 * int(workers))))
                # workers start with Ctrl+C ignored (the parent stops them), so a Ctrl+C to the
                # process group does not print a traceback per worker
                with _sigint_ignored():
                    results = pool.map(_build, [self] * len(missing), missing, chunksize=chunk)
                try:
                    for _ in results:
                        bar.advance()
                except BaseException:
                    pool.shutdown(wait=False, cancel_futures=True)  # not the rest of the queue
                    raise
        bar.close()
        return len(missing)

    def __repr__(self) -> str:
        return f"SampleCache({self.root})"


def _unwritable(folder: Path, err: OSError) -> OSError:
    """One line naming the sample cache folder a sample could not be written to."""
    out = OSError(f"sample cache: cannot write a sample to {folder} ({err.strerror or err}); free space "
                  f"there or point paths.cache_dir elsewhere")
    out.errno = err.errno
    return out


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while worker processes are started: they inherit it (Python keeps an
    ignored SIGINT ignored instead of raising KeyboardInterrupt)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _build(cache: SampleCache, key: str) -> str:
    """Worker: build one sample into the cache (nothing big travels back)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cache.get(key)
    return key


__all__ = ["SampleCache", "sample_to_arrays", "sample_from_arrays", "FORMAT_VERSION"]
