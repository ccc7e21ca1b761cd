"""Training callbacks: val evaluation with SR/SPL (and per manipulation), model selection by val
success (paper §4.1), atomic checkpoints, and env-steps/s."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from affnav_sb3.metrics import MANIPULATIONS, record_from_info, summarize


class AffNavEvalCallback(BaseCallback):
    """Every ``eval_freq`` calls, run the first ``n_episodes`` val episodes (sampled, seeded),
    log ``eval/success_rate``, ``eval/spl`` and ``eval/sr_<manipulation>``, keep
    ``best_model.zip`` and append to ``evaluations.npz``. Also logs rollout SR/SPL and env-steps/s.
    """

    def __init__(
        self,
        eval_env,
        run: Path,
        n_episodes: int,
        eval_freq: int,
        deterministic: bool = False,
        seed: int = 0,
    ):
        super().__init__()
        # Like SAVN's A3C evaluation, actions are sampled from the policy by default (a greedy
        # navigation policy often loops without ever choosing Done); seeded, so repeatable.
        self.deterministic, self.seed = deterministic, seed
        self.eval_env, self.run = eval_env, Path(run)
        self.n_episodes, self.eval_freq = n_episodes, eval_freq
        self.best_sr, self.best_spl, self.best_step = -1.0, 0.0, 0
        self.history: list[tuple[int, float, float]] = []
        self._t, self._steps = time.time(), 0
        self._rollout: list[dict] = []
        path = self.run / "evaluations.npz"
        if path.is_file():  # resumed run: keep the curve
            d = np.load(path)
            self.history = list(
                zip(d["timesteps"].tolist(), d["success_rate"].tolist(), d["spl"].tolist())
            )
            if self.history:
                k = int(np.argmax([h[1] for h in self.history]))
                self.best_step, self.best_sr, self.best_spl = self.history[k]

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done and "is_success" in info:
                self._rollout.append(info)
        if len(self._rollout) >= 20:
            self.logger.record(
                "rollout/success_rate_affnav",
                float(np.mean([i["is_success"] for i in self._rollout])),
            )
            self.logger.record("rollout/spl", float(np.mean([i["spl"] for i in self._rollout])))
            self.logger.record(
                "rollout/path_length", float(np.mean([i["path_length"] for i in self._rollout]))
            )
            self._rollout.clear()
        if self.n_calls % 50 == 0:
            now = time.time()
            steps = self.num_timesteps - self._steps
            self.logger.record("time/env_steps_per_s", steps / max(now - self._t, 1e-9))
            self._t, self._steps = now, self.num_timesteps
        if self.n_calls % self.eval_freq == 0:
            self.evaluate(self.model)
        return True

    def evaluate(self, model) -> dict:
        import torch as th

        env = self.eval_env
        records = []
        rng_state = th.get_rng_state()
        th.manual_seed(self.seed)
        for k in range(min(self.n_episodes, len(env.get_attr("episodes")[0]))):
            env.env_method("reset", options={"episode_id": k})
            obs = env.env_method("_observe")[0]
            obs = {key: v[None] for key, v in obs.items()}
            state, done = None, False
            while not done:
                action, state = model.predict(obs, state=state, deterministic=self.deterministic)
                obs, _, dones, infos = env.step(action)
                done = bool(dones[0])
            info = infos[0]
            records.append(record_from_info(info))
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
        if sr > self.best_sr:
            self.best_sr, self.best_spl, self.best_step = sr, spl_, step
            _save_atomic(model, self.run / "best_model.zip")
            print(f"new best val SR {sr:.3f} (SPL {spl_:.3f}) at step {step}")
        t, a, b = zip(*self.history)
        tmp = self.run / ".evaluations.tmp.npz"
        np.savez(tmp, timesteps=np.array(t), success_rate=np.array(a), spl=np.array(b))
        os.replace(tmp, self.run / "evaluations.npz")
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
            self.bar.set_postfix(
                SR=f"{np.mean([i['is_success'] for i in self._done]):.3f}",
                SPL=f"{np.mean([i['spl'] for i in self._done]):.3f}",
                refresh=False,
            )
        self.bar.update(0)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class AtomicCheckpointCallback(BaseCallback):
    """Save ``model_<steps>_steps.zip`` every ``save_freq`` calls, via a temporary file."""

    def __init__(self, folder: Path, save_freq: int):
        super().__init__()
        self.folder, self.save_freq = Path(folder), save_freq

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save(self.model)
        return True

    def save(self, model) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        _save_atomic(model, self.folder / f"model_{model.num_timesteps}_steps.zip")


def _save_atomic(model, path: Path) -> None:
    tmp = path.with_name(f".tmp_{path.name}")
    model.save(tmp)
    os.replace(tmp, path)
