"""Training callbacks: val evaluation with SR/SPL (and per manipulation), model selection by val
success (paper §4.1), atomic checkpoints, and env-steps/s.

Each exists because SB3's own lacks something: :class:`AffNavEvalCallback` runs *fixed* val
episodes (a stratified subset, several envs stepped together by
:func:`~affnav_sb3.rollout.run_fixed_episodes`) with SR/SPL per manipulation, where
``EvalCallback`` runs whatever episodes the env draws; :class:`AtomicCheckpointCallback` writes
through a temporary file, so a kill never leaves a truncated zip for ``--resume``;
:class:`ProgressBar` shows SR and SPL and needs no ``rich``. They work on any env that sets
``info["is_success"]``; SPL is logged when the env reports it.
"""

from __future__ import annotations

import logging
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from affnav_sb3.atomic import atomic_path
from affnav_sb3.dataset.episodes import stratified_subset
from affnav_sb3.metrics import MANIPULATIONS, is_flat, summarize
from affnav_sb3.models import UsageError
from affnav_sb3.rollout import model_predictor, run_fixed_episodes

log = logging.getLogger(__name__)


class AffNavEvalCallback(BaseCallback):
    """Every ``eval_freq`` calls (0: never), run a fixed subset of ``n_episodes`` val episodes
    (sampled, seeded), log ``eval/success_rate``, ``eval/spl`` and ``eval/sr_<manipulation>``,
    keep ``best_model.zip`` and append to ``evaluations.npz``. Also logs rollout SR/SPL and
    env-steps/s, and counts the training episodes that have ended (``episodes`` in
    ``evaluations.npz``: Fig. 5's x axis, which the paper gives in training episodes).

    The subset is :func:`~affnav_sb3.dataset.episodes.stratified_subset`: every manipulation
    in proportion and every val scene present, so the best model is not picked on one kitchen.

    :param eval_envs: val envs stepped together (one batched forward per step).
    :param resume_step: the step of the checkpoint a resumed run continues from; evaluations
        after it (from the stretch that the kill threw away) are dropped.
    :param stop_when_flat: stop training once :func:`is_flat` holds with this tolerance (SR
        points); 0: never.
    """

    def __init__(
        self,
        eval_envs: Sequence[gym.Env],
        run: Path,
        n_episodes: int,
        eval_freq: int,
        deterministic: bool = False,
        seed: int = 0,
        resume_step: int | None = None,
        stop_when_flat: float = 0.0,
    ):
        super().__init__()
        self.stop_when_flat = stop_when_flat
        # Like SAVN's A3C evaluation, actions are sampled from the policy by default (a greedy
        # navigation policy often loops without ever choosing Done); seeded, so repeatable.
        self.deterministic, self.seed = deterministic, seed
        self.eval_envs, self.run = list(eval_envs), Path(run)
        self.n_episodes, self.eval_freq = n_episodes, eval_freq
        self.best_sr, self.best_spl, self.best_step = -1.0, 0.0, 0
        self.history: list[tuple[int, float, float]] = []
        self.episodes: list[float] = []  # training episodes ended by each evaluation
        # Val SR per manipulation at each evaluation (NaN where the subset has none): Fig. 5b.
        self.per_manipulation: dict[str, list[float]] = {m: [] for m in MANIPULATIONS}
        self._t, self._steps = time.time(), 0
        self._rollout: list[dict] = []
        path = self.run / "evaluations.npz"
        if path.is_file():  # resumed run: keep the curve
            d = load_evaluations(path)
            self.history = list(
                zip(d["timesteps"].tolist(), d["success_rate"].tolist(), d["spl"].tolist())
            )

            def column(key: str) -> list[float]:  # NaN where a run from before the key has none
                saved = d[key].tolist() if key in d else []
                return saved + [float("nan")] * (len(self.history) - len(saved))

            for m in MANIPULATIONS:
                self.per_manipulation[m] = column(f"sr_{m.lower()}")
            self.episodes = column("episodes")
            if resume_step is not None:
                keep = [h[0] <= resume_step for h in self.history]
                self.history = [h for h, k in zip(self.history, keep) if k]
                for m, v in self.per_manipulation.items():
                    self.per_manipulation[m] = [x for x, k in zip(v, keep) if k]
                self.episodes = [x for x, k in zip(self.episodes, keep) if k]
            if self.history:
                k = int(np.argmax([h[1] for h in self.history]))
                self.best_step, self.best_sr, self.best_spl = self.history[k]
        self._subset: list[int] | None = None

    @property
    def flat(self) -> bool:
        """Whether the val curve so far is flat (always False without ``stop_when_flat``)."""
        return is_flat([h[1] for h in self.history], self.stop_when_flat)

    @property
    def train_episodes(self) -> int:
        """Training episodes ended so far. Kept in the model's ``affnav`` record, which SB3
        saves with every checkpoint, so that a resumed run counts on from its checkpoint."""
        meta = getattr(self.model, "affnav", None)
        return int(meta.get("train_episodes", 0)) if isinstance(meta, dict) else 0

    def _on_step(self) -> bool:
        if self.flat:  # a resumed run that had already flattened trains no further
            log.info("val SR curve flat within %s points: stopping", self.stop_when_flat)
            return False
        ended = int(np.sum(self.locals["dones"]))
        if ended:
            if not isinstance(getattr(self.model, "affnav", None), dict):
                self.model.affnav = {}  # a model built outside affnav_sb3.train (rl_zoo3)
            self.model.affnav["train_episodes"] = self.train_episodes + ended
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done and "is_success" in info:
                self._rollout.append(info)
        if len(self._rollout) >= 20:
            self.logger.record(
                "rollout/success_rate_affnav",
                float(np.mean([i["is_success"] for i in self._rollout])),
            )
            for key in ("spl", "path_length"):
                if all(key in i for i in self._rollout):
                    self.logger.record(
                        f"rollout/{key}", float(np.mean([i[key] for i in self._rollout]))
                    )
            self._rollout.clear()
        if self.n_calls % 50 == 0:
            now = time.time()
            steps = self.num_timesteps - self._steps
            self.logger.record("time/env_steps_per_s", steps / max(now - self._t, 1e-9))
            self._t, self._steps = now, self.num_timesteps
        if self.eval_freq and self.n_calls % self.eval_freq == 0:
            self.evaluate(self.model)
            if self.flat:
                log.info("val SR curve flat within %s points: stopping", self.stop_when_flat)
                return False
        return True

    def evaluate(self, model) -> dict:
        import torch as th

        rng_state = th.get_rng_state()
        th.manual_seed(self.seed)
        if self._subset is None:
            self._subset = stratified_subset(self.eval_envs[0].unwrapped.episodes, self.n_episodes)
        predict = model_predictor(model, self.deterministic)
        records = run_fixed_episodes(predict, self.eval_envs, self._subset, seed=self.seed)
        th.set_rng_state(rng_state)  # evaluation must not shift the training's randomness
        s = summarize(records)
        sr, spl_ = s["all"]["sr"], s["all"]["spl"]
        self.logger.record("eval/success_rate", sr)
        self.logger.record("eval/spl", spl_)
        for m in MANIPULATIONS:
            if s["manipulations"][m]["n"]:
                self.logger.record(f"eval/sr_{m.lower()}", s["manipulations"][m]["sr"])
        step = model.num_timesteps
        self.history.append((step, sr, spl_))
        self.episodes.append(float(self.train_episodes))
        for m in MANIPULATIONS:
            n = s["manipulations"][m]["n"]
            self.per_manipulation[m].append(s["manipulations"][m]["sr"] if n else float("nan"))
        if sr > self.best_sr:
            self.best_sr, self.best_spl, self.best_step = sr, spl_, step
            save_atomic(model, self.run / "best_model.zip")
            log.info("new best val SR %.3f (SPL %.3f) at step %d", sr, spl_, step)
        t, a, b = zip(*self.history)
        per = {f"sr_{m.lower()}": np.array(v) for m, v in self.per_manipulation.items()}
        with atomic_path(self.run / "evaluations.npz", ".npz") as tmp:
            np.savez(
                tmp,
                timesteps=np.array(t),
                success_rate=np.array(a),
                spl=np.array(b),
                episodes=np.array(self.episodes),
                **per,
            )
        self.logger.dump(step)
        return s


class ProgressBar(BaseCallback):
    """A tqdm bar over timesteps with the rollout SR and SPL, and the time left."""

    def __init__(self, total: int):
        super().__init__()
        self.total = total
        self._done: list[dict] = []

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=self.total,
            initial=self.model.num_timesteps,
            unit="step",
            desc="training",
            dynamic_ncols=True,
            mininterval=1.0,
        )

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done and "is_success" in info:
                self._done = (self._done + [info])[-200:]
        self.bar.n = self.model.num_timesteps
        if self.n_calls % 20 == 0 and self._done:
            shown = {"SR": f"{np.mean([i['is_success'] for i in self._done]):.3f}"}
            if all("spl" in i for i in self._done):
                shown["SPL"] = f"{np.mean([i['spl'] for i in self._done]):.3f}"
            self.bar.set_postfix(shown, refresh=False)
        self.bar.update(0)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def checkpoints(run: Path) -> list[Path]:
    """A run folder's checkpoints (:class:`AtomicCheckpointCallback`'s files), by their steps."""
    found = Path(run).glob("checkpoints/model_*_steps.zip")
    return sorted(found, key=lambda p: int(p.stem.split("_")[1]))


class AtomicCheckpointCallback(BaseCallback):
    """Save ``model_<steps>_steps.zip`` every ``save_freq`` calls (0: never), via a temporary
    file (SB3's ``CheckpointCallback`` writes in place, so a kill can leave a broken zip).

    :param keep: the newest checkpoints kept, older ones deleted once a new one is whole (0: all;
        a 5M-step run saved every 100k steps otherwise holds 50 of 20 MB)."""

    def __init__(self, folder: Path, save_freq: int, keep: int = 0):
        super().__init__()
        self.folder, self.save_freq, self.keep = Path(folder), save_freq, keep

    def _on_step(self) -> bool:
        if self.save_freq and self.n_calls % self.save_freq == 0:
            self.save(self.model)
        return True

    def save(self, model) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        save_atomic(model, self.folder / f"model_{model.num_timesteps}_steps.zip")
        if self.keep:
            for old in checkpoints(self.folder.parent)[: -self.keep]:
                old.unlink(missing_ok=True)


def load_evaluations(path: Path) -> dict[str, np.ndarray]:
    """A run's ``evaluations.npz``, checked: every array of the curve, of one length.

    :raises UsageError: naming the file and the fix, when it does not parse.
    """
    try:
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
        n = len(d["timesteps"])
        if any(len(d[k]) != n for k in ("success_rate", "spl")):
            raise ValueError("arrays of different lengths")
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UsageError(
            f"{path} does not parse ({why}); delete it to resume without the val curve so far"
        ) from None
    return d


def save_atomic(model, path: Path) -> None:
    """``model.save(path)`` through a temporary file, so that ``path`` is whole or absent."""
    with atomic_path(path, ".zip") as tmp:
        model.save(tmp)
