"""Checkpoint → self-describing ONNX file (opset 18, dynamic batch, semkp metadata)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from semkp_rs.model_info import METADATA_KEY, KeypointModelInfo
from semkp_rs.training import engine
from semkp_rs.training.engine import check_exportable, check_parity
from semkp_rs.training.loop import load_checkpoint, model_from_checkpoint

OPSET = 18


def export_model(
    model: torch.nn.Module, info: KeypointModelInfo, out: str | Path, source="the network"
) -> float:
    """Write ``model`` as ONNX with ``info`` in its metadata; returns max |ORT − PyTorch| over its
    outputs (the heatmaps, and the azimuth bins' probabilities of a viewpoint head)."""
    out = Path(out)
    model = model.eval().float()
    check_exportable(model, source)
    size = info.input_size
    example = torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(0))
    graph = _Exported(model).eval()
    names = ["heatmaps", "viewpoint"][: len(graph(example))]
    program = torch.onnx.export(
        graph,
        (example,),
        dynamo=True,
        opset_version=OPSET,
        input_names=["image"],
        output_names=names,
        dynamic_shapes={"x": {0: torch.export.Dim("batch")}},
        external_data=False,
        verbose=False,
    )
    proto = program.model_proto
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, info.to_json()
    proto.doc_string = f"semkp keypoint network ({info.arch})"
    onnx.checker.check_model(proto)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(proto, str(out))

    probe = torch.randn(3, 3, size, size, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = [o.numpy() for o in graph(probe)]
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = session.run(None, {"image": probe.numpy()})
    return check_parity(max(float(np.abs(g - e).max()) for g, e in zip(got, expected)), out)


class _Exported(torch.nn.Module):
    """The graph's outputs as a tuple: the heatmaps, then whatever else the network exports."""

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        exported = getattr(self.model, "forward_exported", None)
        return exported(x) if exported is not None else (self.model(x),)


def export_onnx(checkpoint: str | Path, out: str | Path) -> float:
    """Export a training checkpoint; returns the parity figure of :func:`export_model`."""
    state = load_checkpoint(checkpoint)
    info = replace(state["model_info"], training=engine.cumulative_record(state, "model_info"))
    return export_model(model_from_checkpoint(state), info, out, source=checkpoint)
