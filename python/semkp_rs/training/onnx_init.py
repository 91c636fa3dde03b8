"""Starting a training run from a shipped ONNX keypoint network (``semkp train --init M.onnx``),
so that runs add up across sessions without keeping their checkpoints.

The exporter folds each batch normalisation into the convolution before it (the file holds the
folded ``<conv>.weight`` and ``<conv>.weight_bias``), so the file has no batch statistics. They are
restored so that the network computes exactly the file's function in eval mode *and* behaves like
it in train mode: with the folded convolution ``W x + b`` in place, each normalisation's input
statistics (mean μ, variance σ², per channel) are measured on training crops, and the layer is set
to ``running_mean = μ``, ``running_var = σ²``, ``weight = √(σ² + ε)``, ``bias = b + μ``, so that its
eval output ``(Wx − μ)/√(σ² + ε)·√(σ² + ε) + b + μ`` is ``W x + b`` again, while a training batch,
normalised by its own statistics, sees about the same thing. The result is checked against ONNX
Runtime on the file itself before training starts.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from semkp_rs.errors import ModelFileError
from semkp_rs.model_info import KeypointModelInfo
from semkp_rs.onnx_session import open_session

#: The suffix the exporter gives a convolution's bias once a batch normalisation is folded into it.
FOLDED_BIAS_SUFFIX = "_bias"
#: What the exporter may put before a module's name: nothing (files exported before the graph
#: wrapper), or the wrapper's attribute (``_Exported.model``).
NAME_PREFIXES = ("", "model.")
#: Largest |PyTorch − ONNX Runtime| on the heatmaps accepted for a network read from a file.
INIT_PARITY = 1e-4


def is_onnx_file(path: str | Path) -> bool:
    """Whether ``path`` names an ONNX file (by its suffix: a checkpoint is ``.pt``)."""
    return Path(path).suffix.lower() == ".onnx"


def read_onnx_network(path: str | Path) -> tuple[KeypointModelInfo, dict[str, np.ndarray]]:
    """An exported keypoint network's metadata and its initialisers (name → array)."""
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    _, meta = open_session(path, None, 1, "initial network")  # ModelFileError: missing, not ONNX, no metadata
    try:
        info = KeypointModelInfo.from_json(meta)
    except ModelFileError as e:  # e.g. the object detector's file
        raise ModelFileError(f"{path} is not a keypoint network ({e})") from None
    try:
        proto = onnx.load(str(path))
        tensors = {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}
    except Exception as e:  # onnx raises DecodeError, ValueError, … for a damaged file
        raise ModelFileError(f"cannot read the weights of {path}: {type(e).__name__}") from None
    return info, tensors


def _conv_batchnorm_pairs(model: nn.Module, input_size: int) -> list[tuple[str, str]]:
    """(convolution, batch normalisation) module names where the normalisation takes the
    convolution's output: consecutive leaf calls of one forward pass, the second consuming the
    first's output."""
    names = {m: n for n, m in model.named_modules()}
    calls: list[tuple[nn.Module, torch.Tensor, torch.Tensor]] = []
    hooks = [
        m.register_forward_hook(lambda m, i, o: calls.append((m, i[0], o)))
        for m in model.modules()
        if isinstance(m, (nn.Conv2d, nn.BatchNorm2d))
    ]
    try:
        with torch.no_grad():
            model.eval()(torch.zeros(1, 3, input_size, input_size))
    finally:
        for h in hooks:
            h.remove()
    pairs = []
    for (prev, _, prev_out), (m, m_in, _) in zip(calls, calls[1:]):
        if isinstance(m, nn.BatchNorm2d) and isinstance(prev, nn.Conv2d) and m_in is prev_out:
            pairs.append((names[prev], names[m]))
    return pairs


def load_onnx_weights(
    model: nn.Module, path: str | Path, tensors: dict[str, np.ndarray], batches: Iterable[torch.Tensor]
) -> float:
    """Fill ``model`` (the architecture the file was exported from) with the file's weights,
    restoring the folded batch statistics from ``batches`` (training inputs, N×3×S×S); returns
    max |PyTorch − ONNX Runtime| on a probe, :class:`ModelFileError` when the file does not hold
    this network or computes something else."""
    size = model.config.input_size
    pairs = _conv_batchnorm_pairs(model, size)
    state = model.state_dict()
    new: dict[str, torch.Tensor] = {}

    first = next(iter(state))
    prefix = next((p for p in NAME_PREFIXES if f"{p}{first}" in tensors), "")

    def take(name: str, target: str) -> None:
        name = prefix + name
        if name not in tensors:
            raise ModelFileError(f"{path} is not this network: it lacks the tensor {name}")
        value = torch.from_numpy(np.array(tensors[name], dtype=np.float32))
        if value.shape != state[target].shape:
            raise ModelFileError(
                f"{path} is not this network: {name} is {tuple(value.shape)}, "
                f"not {tuple(state[target].shape)}"
            )
        new[target] = value

    for module_name, module in model.named_modules():
        if isinstance(module, (nn.Conv2d, nn.Linear)):
            take(f"{module_name}.weight", f"{module_name}.weight")
            if module.bias is not None:
                take(f"{module_name}.bias", f"{module_name}.bias")
    for conv, bn in pairs:
        take(f"{conv}.weight{FOLDED_BIAS_SUFFIX}", f"{bn}.bias")
        module = model.get_submodule(bn)
        # Identity normalisation: eval mode computes the folded convolution exactly.
        new[f"{bn}.running_mean"] = torch.zeros(module.num_features)
        new[f"{bn}.running_var"] = torch.ones(module.num_features)
        new[f"{bn}.weight"] = torch.full((module.num_features,), float(np.sqrt(1.0 + module.eps)))
    left = sorted(k for k in state if k not in new and not k.endswith("num_batches_tracked"))
    if left:
        raise ModelFileError(f"{path} is not this network: nothing in it for {left[:3]}")
    model.load_state_dict({**state, **new})
    _restore_batch_statistics(model, [bn for _, bn in pairs], batches)
    return _parity_with_file(model, path, size)


def _restore_batch_statistics(model: nn.Module, norms: list[str], batches: Iterable[torch.Tensor]) -> None:
    """Measure each normalisation's input mean and variance on ``batches`` (eval mode: the folded
    network) and move them into its running statistics without changing its eval output."""
    modules = [model.get_submodule(n) for n in norms]
    sums = {m: [0.0, 0.0, 0] for m in modules}  # Σx, Σx², count, per channel

    def hook(m, inputs, _output):
        x = inputs[0].detach().double()
        s = sums[m]
        s[0] = s[0] + x.sum(dim=(0, 2, 3))
        s[1] = s[1] + (x * x).sum(dim=(0, 2, 3))
        s[2] += x.shape[0] * x.shape[2] * x.shape[3]

    hooks = [m.register_forward_hook(hook) for m in modules]
    try:
        with torch.no_grad():
            model.eval()
            for x in batches:
                model(x)
    finally:
        for h in hooks:
            h.remove()
    with torch.no_grad():
        for m in modules:
            total, squares, count = sums[m]
            if count == 0:
                raise ModelFileError("no training batch to restore the batch statistics from")
            mean = total / count
            var = (squares / count - mean * mean).clamp_min(0.0)
            m.running_mean.copy_(mean.float())
            m.running_var.copy_(var.float())
            m.bias.add_(mean.float())
            m.weight.copy_(torch.sqrt(var + m.eps).float())


def _parity_with_file(model: nn.Module, path: str | Path, size: int) -> float:
    session, _ = open_session(Path(path), None, 1, "initial network")
    probe = torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        exported = getattr(model, "forward_exported", None)
        expected = exported(probe) if exported is not None else (model(probe),)
    got = session.run(None, {session.get_inputs()[0].name: probe.numpy()})
    diff = max(float(np.abs(g - e.numpy()).max()) for g, e in zip(got, expected))
    if not np.isfinite(diff) or diff > INIT_PARITY:
        raise ModelFileError(
            f"{path} read into this architecture computes other heatmaps (max difference {diff:.2e})"
        )
    return diff
