"""One training engine for every semkp network (keypoints, classes, detector).

A trainer describes its network as a :class:`TrainingTask` (the model, its frozen modules, how to
draw a batch, its loss, its validation, its checkpoint metadata); :func:`run` does the rest, the
same way for all: threads and seeds, the optimiser's learning-rate schedule (linear warm-up, cosine
decay to 1 %, a per-group scale), the steps with a progress bar, a typed error on a non-finite loss,
periodic validation, atomically written checkpoints and history, and resume with the data and torch
random states, so an interrupted run continues with the result it would have had.

Every trainer's config carries the optimisation fields of :data:`OPTIMISATION_FIELDS`
(:class:`~semkp_rs.training.configs.OptimisationConfig`), checked when the config is made and again
when its run starts (:func:`check_config`).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict, fields
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from semkp_rs._core import InvalidParameterError
from semkp_rs.errors import ModelFileError, TrainingDivergedError
from semkp_rs.files import write_atomically
from semkp_rs.training.configs import OptimisationConfig

#: The options every trainer's config has, with the same meaning (:class:`OptimisationConfig`'s).
OPTIMISATION_FIELDS = tuple(f.name for f in fields(OptimisationConfig))
#: The checkpoint each run writes (and rewrites) in its output folder.
CHECKPOINT_NAME = "last.pt"


class TrainingTask(Protocol):  # trainers subclass it, so help() shows these docstrings on theirs
    """What a trainer gives the engine. ``model`` is on the run's device; ``frozen`` modules stay
    in eval mode (their batch statistics fixed) while the rest trains; ``info`` is the model file's
    metadata, stored in checkpoints under ``info_key``."""

    model: torch.nn.Module
    frozen: list
    info: object
    info_key: str

    def optimizer(self) -> torch.optim.Optimizer:
        """The optimiser; each parameter group may carry an ``lr_scale`` (default 1)."""

    def batch(self, rng: np.random.Generator) -> tuple:
        """One training batch, drawn with ``rng`` (the run's data random state)."""

    def loss(self, batch: tuple) -> tuple[torch.Tensor, dict]:
        """The loss of ``batch`` and its named parts (floats) for the history."""

    def validate(self) -> dict | None:
        """Validation figures (None: nothing to validate on)."""

    def describe(self, val: dict) -> str:
        """One line for the progress log."""


def check_device(name) -> torch.device:
    """A torch device this machine has; else :class:`InvalidParameterError` saying why not."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise InvalidParameterError(
            f"invalid device: {name!r} is not a torch device (e.g. cpu, cuda, cuda:1, mps)"
        ) from None
    available = {"cpu": lambda: True, "cuda": torch.cuda.is_available,
                 "mps": lambda: torch.backends.mps.is_available()}  # fmt: skip
    if device.type not in available or not available[device.type]():
        raise InvalidParameterError(f"invalid device: this machine has no {device.type} device for torch")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise InvalidParameterError(
            f"invalid device: {name!r}, this machine has {torch.cuda.device_count()} CUDA devices"
        )
    return device


def check_config(cfg) -> None:
    """A run's start: the config's own checks again (``cfg.check()``: it may have been changed since
    it was made) and its device, which only torch can check (:func:`check_device`); both before any
    data is loaded."""
    cfg.check()
    if cfg.device is not None:
        check_device(cfg.device)


def lr_at(step: int, cfg) -> float:
    """Linear warm-up, then cosine decay to 1 % of the peak (``cfg``: ``lr``, ``warmup_steps``,
    ``steps``)."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))


def check_out(out, resume) -> None:
    """A new run's output folder must not hold another run (its checkpoint or history): a second
    run into it would leave its files beside the first's. Continuing (``resume``) is the one way
    to write into a run's folder; else :class:`InvalidParameterError` saying what to do."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidParameterError(f"--out {out} is a file, not a folder")
    if resume and Path(resume).resolve().parent == out.resolve():
        return  # continuing the run in its own folder
    held = [name for name in (CHECKPOINT_NAME, "history.json") if (out / name).exists()]
    if held:
        raise InvalidParameterError(
            f"{out} already holds a training run ({', '.join(held)}): continue it with "
            f"--resume {out / CHECKPOINT_NAME}, or give a new --out"
        )


def start(cfg) -> tuple[torch.device, np.random.Generator]:
    """Threads, the torch seed (before the model is built: it draws the initial weights) and the
    device; returns the device and the data random state."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device) if cfg.device else None
    if device is None:
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return device, np.random.default_rng(cfg.seed)


def write_checkpoint(path: Path, model, optimizer, step: int, cfg, info_key: str, info, rng, history) -> None:
    """A training state as plain data (tensors, ints, JSON strings), written atomically; the
    model's metadata (``info.to_json()``) under ``info_key``."""
    state = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "step": step,
        "train_config": json.dumps(asdict(cfg)),
        "model_config": json.dumps(model.config.to_dict()),
        info_key: info.to_json(),
        "rng": json.dumps(rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
        "history": json.dumps(history),
    }
    write_atomically(Path(path), lambda f: torch.save(state, f), binary=True)


def read_checkpoint(path: str | Path, info_key: str, parse_info, what: str = "semkp checkpoint") -> dict:
    """A checkpoint written by :func:`write_checkpoint` (``weights_only=True``, no pickle), its
    JSON fields parsed and its metadata by ``parse_info``; :class:`ModelFileError` otherwise."""
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of files that are not ours
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelFileError(f"checkpoint not found: {path}") from None
    except IsADirectoryError:
        raise ModelFileError(f"{path} is a folder, not a checkpoint") from None
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, … for a file that is not one
        # torch's own message is lines of advice about weights_only, not about the file.
        raise ModelFileError(
            f"{path} is not a {what} (torch.load cannot read it as plain tensors: {type(e).__name__})"
        ) from None
    if not isinstance(state, dict) or not {"model", "model_config", info_key} <= set(state):
        raise ModelFileError(f"{path} is not a {what} (no model, model_config, {info_key})")
    try:
        for key in ("train_config", "model_config", "rng", "history"):
            state[key] = json.loads(state[key])
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ModelFileError(f"{path} is not a {what} ({type(e).__name__}: {e})") from None
    state[info_key] = parse_info(state[info_key])
    state["path"] = str(path)
    return state


def cumulative_record(state: dict, info_key: str):
    """The :class:`~semkp_rs.model_info.TrainingRecord` of a checkpoint's weights: the record of
    the weights its run started from plus the run itself (its steps, the crops drawn, its CPU
    time); None when the starting weights' record is unknown."""
    prior = state[info_key].training
    if prior is None:
        return None
    steps = int(state["step"])
    cpu_s = next((e["cpu_s"] for e in reversed(state["history"]) if "cpu_s" in e), 0.0)
    return prior.plus(steps, steps * int(state["train_config"]["batch_size"]), float(cpu_s))


def check_resumable(state: dict, cfg, defaults: dict) -> None:
    """Resuming continues one run: the options that shape its optimiser's parameter groups (what
    is frozen, what is pretrained, the groups' scales) must be the checkpoint's; ``defaults``
    stand for options a checkpoint written before they existed does not record. Else
    :class:`InvalidParameterError` naming each changed option."""
    saved = state["train_config"]
    changed = [
        f"{name} {saved.get(name, default)!r} → {getattr(cfg, name)!r}"
        for name, default in defaults.items()
        if saved.get(name, default) != getattr(cfg, name)
    ]
    if changed:
        raise InvalidParameterError(
            f"checkpoint {state['path']} was trained with other options ({', '.join(changed)}): resume "
            "with its options, or start a new run (--init to fine-tune from its weights)"
        )


def _write_json(path: Path, data) -> None:
    write_atomically(path, lambda f: json.dump(data, f, indent=2))


def run(
    task: TrainingTask,
    cfg,
    rng: np.random.Generator,
    resume_state: dict | None = None,
    progress: bool = True,
    desc: str = "train",
) -> dict:
    """Train ``task`` for ``cfg.steps`` steps (continuing ``resume_state``, a checkpoint read by
    :func:`read_checkpoint` that the trainer has checked is of this network); returns the history,
    the last validation and the metadata. Writes ``last.pt``, ``history.json`` and
    ``train_config.json`` under ``cfg.out``."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    model = task.model
    optimizer = task.optimizer()
    step, history = 0, []
    if resume_state is not None:
        model.load_state_dict(resume_state["model"])
        optimizer.load_state_dict(resume_state["optimizer"])
        step, history = resume_state["step"], resume_state["history"]
        rng.bit_generator.state = resume_state["rng"]
        torch.set_rng_state(resume_state["torch_rng"])
    _write_json(out / "train_config.json", asdict(cfg))

    def set_train():
        model.train()
        for m in task.frozen:  # frozen layers keep their (ImageNet) batch statistics
            m.eval()

    set_train()
    # The bar is closed before an error propagates, so the error's line comes after it.
    with tqdm(total=cfg.steps, initial=step, disable=not progress, desc=desc, unit="step") as bar:
        # A finished run resumed gives its last validation back.
        last_val = next((e["val"] for e in reversed(history) if "val" in e), None)
        t0, seen = time.perf_counter(), 0
        # CPU time adds up over a run's segments (a resumed run continues its predecessor's).
        cpu0, cpu_before = time.process_time(), (history[-1].get("cpu_s", 0.0) if history else 0.0)
        while step < cfg.steps:
            batch = task.batch(rng)
            for g in optimizer.param_groups:
                g["lr"] = lr_at(step, cfg) * g.get("lr_scale", 1.0)
            loss, parts = task.loss(batch)
            if not torch.isfinite(loss):
                raise TrainingDivergedError(
                    f"non-finite loss ({loss.item()}) at step {step + 1}; {out / CHECKPOINT_NAME} holds the "
                    "last good state, if any (resume from it with a lower lr)"
                )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            seen += cfg.batch_size
            rate = seen / (time.perf_counter() - t0)
            bar.set_postfix(loss=f"{loss.item():.3e}", img_s=f"{rate:.1f}")
            bar.update(1)
            if step % cfg.val_every == 0 or step == cfg.steps:
                entry = {"step": step, "loss": loss.item(), **parts, "images_per_s": rate,
                         "time_s": time.perf_counter() - t0}  # fmt: skip
                if not all(torch.isfinite(p).all() for p in model.parameters()):
                    raise TrainingDivergedError(
                        f"non-finite weights after step {step}; {out / CHECKPOINT_NAME} holds the last good "
                        "state, if any (resume from it with a lower lr)"
                    )
                val = task.validate()
                set_train()
                entry["cpu_s"] = cpu_before + time.process_time() - cpu0  # the validation included
                if val is not None:
                    last_val = entry["val"] = val
                    bar.write(f"step {step}: {task.describe(val)}")
                history.append(entry)
                write_checkpoint(out / CHECKPOINT_NAME, model, optimizer, step, cfg, task.info_key, task.info,
                                 rng, history)  # fmt: skip
                _write_json(out / "history.json", history)
    return {"history": history, "val": last_val, "info": task.info}


def draw_samples(samplers, p: np.ndarray, count: int, aug, rng: np.random.Generator) -> list:
    """``count`` training samples: each from a source drawn with probabilities ``p``, then a
    random item of it, augmented with ``aug`` (one draw order for every trainer: resume needs it)."""
    sources = rng.choice(len(samplers), size=count, p=p)
    return [samplers[k].sample(int(rng.integers(len(samplers[k]))), aug, rng) for k in sources]


def param_groups(model: torch.nn.Module, scaled: torch.nn.Module | None, scale: float) -> list[dict]:
    """The trainable parameters in two groups: those of ``scaled`` (e.g. a pretrained encoder) at
    ``scale`` × the learning rate, the rest at 1×; empty groups left out."""
    inside = {id(p) for p in scaled.parameters()} if scaled is not None else set()
    trainable = [p for p in model.parameters() if p.requires_grad]
    groups = [
        {"params": [p for p in trainable if id(p) not in inside], "lr_scale": 1.0},
        {"params": [p for p in trainable if id(p) in inside], "lr_scale": scale},
    ]
    return [g for g in groups if g["params"]]


def check_exportable(model: torch.nn.Module, source) -> None:
    """Every floating-point tensor of ``model`` finite, else :class:`ModelFileError`: a network
    with NaN weights (a diverged run) would give NaN keypoints in every file it is exported to."""
    bad = [k for k, t in model.state_dict().items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if bad:
        raise ModelFileError(
            f"{source} has non-finite weights in {len(bad)} tensors (e.g. {bad[0]}): a diverged run; "
            "not exported"
        )


def check_parity(diff: float, out: Path, tolerance: float = 1e-3) -> float:
    """The exported file's largest ONNX Runtime − PyTorch difference, when finite and within
    ``tolerance``; else the file is removed and :class:`ModelFileError` says why."""
    if not math.isfinite(diff) or diff > tolerance:
        Path(out).unlink(missing_ok=True)
        raise ModelFileError(
            f"the exported network disagrees with PyTorch (largest difference {diff}, tolerance "
            f"{tolerance}); {out} not written"
        )
    return diff
