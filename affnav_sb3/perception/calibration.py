"""Calibrated manipulation probabilities: Platt scaling of the classifier's logits on val frames.

The OMG re-weights each manipulation node by the classifier's ``P_i`` (§3.1 (2)). A classifier
trained on the training kitchens can be badly calibrated on others (on ``small``'s test kitchen,
mean P was 0.06 for Heat where the true rate is 0.38), so the manipulation nodes barely move
with the view. ``--probabilities calibrated`` replaces ``sigmoid(z)`` by
``sigmoid(a_i z + b_i)``, with ``(a_i, b_i)`` fitted per manipulation by maximum likelihood on
val frames (Platt, 1999). Temperature scaling (Guo et al., 2017) is the special case ``b_i = 0``
with one shared ``a``; it cannot move a probability across 0.5, so it cannot correct a shift in
the mean, which is what the measurement above shows. The paper is silent on calibration: raw P
is the default.

The fit is stored beside the checkpoint (``<classifier>.calibration.json``) with the
checkpoint's SHA-256, and recomputed when that changes.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import torch as th

from affnav_sb3.atomic import write_atomic
from affnav_sb3.perception.manipulation import checkpoint_sha256, load_classifier

log = logging.getLogger(__name__)

#: Val frames the fit reads (spread over every val scene), and their sampling seed.
CALIBRATION_FRAMES = 3000
CALIBRATION_SEED = 2


def fit_platt(
    logits: np.ndarray, labels: np.ndarray, steps: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """Per-class ``(scale, bias)`` minimising the binary cross-entropy of
    ``sigmoid(scale * logits + bias)`` against ``labels``.

    :param logits: ``(N, C)`` raw logits.
    :param labels: ``(N, C)`` 0/1 targets.
    :return: two ``(C,)`` float32 arrays.
    """
    z = th.as_tensor(np.asarray(logits), dtype=th.float64)
    y = th.as_tensor(np.asarray(labels), dtype=th.float64)
    if z.ndim != 2 or z.shape != y.shape or len(z) == 0:
        raise ValueError(f"logits {tuple(z.shape)} and labels {tuple(y.shape)}: need (N, C), N > 0")
    scale = th.ones(z.shape[1], dtype=th.float64, requires_grad=True)
    bias = th.zeros(z.shape[1], dtype=th.float64, requires_grad=True)
    opt = th.optim.LBFGS([scale, bias], max_iter=steps, line_search_fn="strong_wolfe")

    def closure() -> th.Tensor:
        opt.zero_grad()
        loss = th.nn.functional.binary_cross_entropy_with_logits(z * scale + bias, y)
        loss.backward()
        return loss

    opt.step(closure)
    return scale.detach().numpy().astype(np.float32), bias.detach().numpy().astype(np.float32)


def calibration_path(classifier: str | Path) -> Path:
    """Where the fit of a classifier checkpoint is stored."""
    return Path(classifier).with_name(Path(classifier).stem + ".calibration.json")


def calibration_for(dataset: str | Path, classifier: str | Path) -> dict:
    """The Platt fit of a classifier checkpoint on the dataset's val frames (stored, reused).

    :return: ``{"scale", "bias", "classifier_sha256", "val_frames", "mean_p_raw",
        "mean_p_calibrated", "positive_rate", "nll_raw", "nll_calibrated"}``.
    """
    from affnav_sb3.perception.train_manipulation import frames_and_labels

    path, sha = calibration_path(classifier), checkpoint_sha256(classifier)
    if path.is_file():
        try:
            stored = json.loads(path.read_text())
            if stored.get("classifier_sha256") == sha:
                return stored
        except (OSError, ValueError):
            pass  # damaged: fitted again below
    x, y = frames_and_labels(Path(dataset), "val", CALIBRATION_FRAMES, CALIBRATION_SEED)
    model = load_classifier(classifier)
    with th.no_grad():
        z = th.cat([model(th.as_tensor(x[i : i + 256]))[1] for i in range(0, len(x), 256)]).numpy()
    scale, bias = fit_platt(z, y)

    def nll(s: np.ndarray, b: np.ndarray) -> float:
        zz = th.as_tensor(z * s + b, dtype=th.float64)
        yy = th.as_tensor(y, dtype=th.float64)
        return float(th.nn.functional.binary_cross_entropy_with_logits(zz, yy))

    out = {
        "scale": scale.tolist(),
        "bias": bias.tolist(),
        "classifier_sha256": sha,
        "val_frames": len(x),
        "mean_p_raw": (1 / (1 + np.exp(-z))).mean(0).tolist(),
        "mean_p_calibrated": (1 / (1 + np.exp(-(z * scale + bias)))).mean(0).tolist(),
        "positive_rate": np.asarray(y, float).mean(0).tolist(),
        "nll_raw": nll(np.ones_like(scale), np.zeros_like(bias)),
        "nll_calibrated": nll(scale, bias),
    }
    write_atomic(path, json.dumps(out, indent=1) + "\n")
    log.info("calibrated %s on %d val frames -> %s", classifier, len(x), path)
    return out
