"""What kind of orientation and velocity errors a detector makes, per class (how docs/history.md's velocity study was diagnosed).

The nuScenes TP errors (AOE, AVE) say how large the errors are, not what they are. Here the
predictions are matched to ground truth as the devkit matches its true positives (per class, in
descending score order, nearest unmatched centre within ``dist`` metres; the devkit's class
ranges are not applied), and for each class:

- ``yaw_flip``: the share of matches whose heading is off by more than 3/4 pi (front/back
  confusion), ``yaw_good`` the share within pi/8, ``yaw_median`` the median error (radians);
  ``yaw_flip_still`` and ``yaw_flip_moving``, the flips among still and moving objects (a
  labelled speed of at most 0.2 m/s, over 1 m/s): motion tells a moving object's front, only
  its shape and appearance a parked one's;
- for matches with a finite labelled velocity: ``vel_slope``, the least-squares b in
  pred ~ b * gt (1 = right scale, 0 = regression to zero, < 0 = sign error); and the mean velocity
  error (m/s) as predicted (``vel_err``), negated (``vel_err_negated``), with x/y swapped
  (``vel_err_swapped``) and if zero were predicted (``vel_err_zero``). A sign or axis defect shows
  as a much smaller error under that hypothesis; ``moving_opposite`` is the share of moving
  objects (over 1 m/s) whose predicted velocity points backwards;
- ``vel_err_moving`` and ``vel_err_still``, the mean velocity error over moving objects and over
  still ones (at most 0.2 m/s, the attributes' threshold), with ``still_share`` and
  ``still_speed_median``, the median speed predicted for still objects: one regression serving
  both can hold a floor of speed on every still object while it shrinks the moving ones.

Inputs are the evaluator's per-sample dicts (``center``, ``yaw``, ``velocity``, ``name``, and
``score`` for predictions), as ``fusionlab.train.evaluation`` builds them.
"""

from __future__ import annotations

import numpy as np

MOVING = 1.0  # m/s: a labelled speed above this counts as moving for ``moving_opposite``
STILL = 0.2  # m/s: a labelled speed at most this counts as still (model.head.MOVING_SPEED)


def _matches(gt: dict, pred: dict, cls: str, dist: float) -> list[tuple[dict, int, dict, int]]:
    """(gt sample, gt index, pred sample, pred index) pairs, the devkit's greedy centre matching.

    Matching never crosses samples, so each sample is matched on its own (in descending score
    order, ties by index, as the devkit's global order has them), from one distance matrix.
    """
    pairs = []
    for key, p in pred.items():
        g = gt.get(key)
        if g is None:
            continue
        pj = np.flatnonzero(np.asarray(p["name"]) == cls)
        gi = np.flatnonzero(np.asarray(g["name"]) == cls)
        if not len(pj) or not len(gi):
            continue
        pj = pj[np.argsort(-np.asarray(p["score"])[pj], kind="stable")]
        d = np.linalg.norm(p["center"][pj, None, :2] - g["center"][None, gi, :2], axis=2)
        free = np.ones(len(gi), bool)
        for row, j in zip(d, pj):
            row = np.where(free, row, np.inf)
            best = int(np.argmin(row))
            if row[best] <= dist:
                free[best] = False
                pairs.append((g, int(gi[best]), p, int(j)))
    return pairs


def _mean_err(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.linalg.norm(pred - gt, axis=1).mean())


def error_breakdown(gt: dict, pred: dict, classes: list[str], dist: float = 2.0) -> dict:
    """Per class: ``n`` matches and the yaw and velocity figures described in the module doc."""
    out = {}
    for cls in classes:
        pairs = _matches(gt, pred, cls, dist)
        row: dict = {"n": len(pairs)}
        if pairs:
            dyaw = np.array([g["yaw"][i] - p["yaw"][j] for g, i, p, j in pairs])
            err = np.abs((dyaw + np.pi) % (2 * np.pi) - np.pi)
            flip = err > 0.75 * np.pi
            row.update(yaw_median=float(np.median(err)), yaw_flip=float(np.mean(flip)),
                       yaw_good=float(np.mean(err < np.pi / 8)))
            gv = np.array([g["velocity"][i] for g, i, _, _ in pairs], float)
            pv = np.array([p["velocity"][j] for _, _, p, j in pairs], float)
            labelled = np.isfinite(gv).all(1)
            speed = np.linalg.norm(np.where(labelled[:, None], gv, 0.0), axis=1)
            for name, of in (("still", labelled & (speed <= STILL)), ("moving", speed > MOVING)):
                row[f"yaw_flip_{name}"] = float(np.mean(flip[of])) if of.any() else None
            ok = labelled & np.isfinite(pv).all(1)
            gv, pv = gv[ok], pv[ok]
            if len(gv):
                denom = float((gv * gv).sum())
                speed = np.linalg.norm(gv, axis=1)
                moving, still = speed > MOVING, speed <= STILL
                row.update(
                    n_velocity=int(len(gv)),
                    vel_slope=float((pv * gv).sum() / denom) if denom > 0 else None,
                    vel_err=_mean_err(pv, gv), vel_err_negated=_mean_err(-pv, gv),
                    vel_err_swapped=_mean_err(pv[:, ::-1], gv),
                    vel_err_zero=_mean_err(np.zeros_like(pv), gv),
                    moving_opposite=(float(np.mean((pv[moving] * gv[moving]).sum(1) < 0))
                                     if moving.any() else None),
                    vel_err_moving=_mean_err(pv[moving], gv[moving]) if moving.any() else None,
                    vel_err_still=_mean_err(pv[still], gv[still]) if still.any() else None,
                    still_share=float(still.mean()),
                    still_speed_median=(float(np.median(np.linalg.norm(pv[still], axis=1)))
                                        if still.any() else None),
                )
        out[cls] = row
    return out


def format_breakdown(name: str, metrics: dict) -> str:
    """One Markdown table: a row per class with AP, AOE, AVE and ``metrics["errors"]`` (this
    module's breakdown) figures."""
    def f(v, digits=2):
        return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}f}"

    lines = [f"### {name}: mAP {metrics['mAP']:.4f}, NDS {metrics['NDS']:.4f}, "
             f"mAOE {metrics['mAOE']:.3f}, mAVE {metrics['mAVE']:.3f}", "",
             "| class | AP | AOE | AVE | matches | yaw flips | still | moving | yaw < pi/8 | vel slope | vel err | "
             "negated | swapped | zero | still share | still err | still speed | moving err |",
             "|---|" + "---:|" * 17]
    for cls, row in metrics["per_class"].items():
        e = metrics["errors"].get(cls, {})
        lines.append(
            f"| {cls} | {f(row['AP'], 3)} | {f(row.get('AOE'))} | {f(row.get('AVE'))} | {e.get('n', 0)} | "
            f"{f(e.get('yaw_flip'))} | {f(e.get('yaw_flip_still'))} | {f(e.get('yaw_flip_moving'))} | "
            f"{f(e.get('yaw_good'))} | {f(e.get('vel_slope'))} | "
            f"{f(e.get('vel_err'))} | {f(e.get('vel_err_negated'))} | {f(e.get('vel_err_swapped'))} | "
            f"{f(e.get('vel_err_zero'))} | {f(e.get('still_share'))} | {f(e.get('vel_err_still'))} | "
            f"{f(e.get('still_speed_median'))} | {f(e.get('vel_err_moving'))} |")
    return "\n".join(lines)
