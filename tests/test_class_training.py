"""A tiny render → train → export → benchmark → predict round trip for two classes, by the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cad_fixture import write_cad_fixture

import semkp_rs as sk
from semkp_rs.cli import main
from semkp_rs.render.class_renders import load_class_renders

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")
pytest.importorskip("moderngl")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("classes")
    cad = write_cad_fixture(root / "cad")
    common = ["--cad", str(cad), "--size", "64", "--workers", "1"]
    try:
        from semkp_rs.render.renderer import Renderer

        Renderer(8, 8).close()
    except sk.RenderError as e:
        pytest.skip(f"no headless OpenGL here: {e}")
    assert main(["render-classes", *common, "--out", str(root / "train"), "--per-model", "4"]) == 0
    assert main(["render-classes", *common, "--out", str(root / "test"), "--per-model", "3",
                 "--split", "test", "--seed", "1"]) == 0  # fmt: skip
    assert main(["train-classes", "--renders", str(root / "train"), "--out", str(root / "net"),
                 "--steps", "3", "--input-size", "32", "--width", "16", "--batch-size", "4",
                 "--val-every", "3", "--val-fraction", "0.25", "--threads", "1"]) == 0  # fmt: skip
    assert main(["export", str(root / "net" / "last.pt"), str(root / "net.onnx")]) == 0
    return root, cad


def test_lite0_with_a_viewpoint_head_trains_exports_and_predicts(trained):
    """``--viewpoint-bins``: an azimuth classifier beside the heatmaps, trained on the renders'
    azimuths, exported as the graph's second output (probabilities per bin), named in the
    metadata; inference on the heatmaps is unchanged."""
    import onnxruntime as ort

    root, _ = trained
    net, onnx_file = root / "net_view", root / "net_view.onnx"
    assert main(["train-classes", "--renders", str(root / "train"), "--out", str(net), "--arch", "lite0",
                 "--viewpoint-bins", "8", "--steps", "2", "--input-size", "64", "--width", "16",
                 "--batch-size", "4", "--val-every", "2", "--val-fraction", "0.25",
                 "--threads", "1"]) == 0  # fmt: skip
    history = json.loads((net / "history.json").read_text())
    view = history[-1]["val"]["viewpoint"]
    assert 0.0 <= view["bin_accuracy"] <= 1.0 and 0.0 <= view["off_90"] <= 1.0
    assert np.isfinite(history[-1]["viewpoint_loss"])
    assert main(["export", str(net / "last.pt"), str(onnx_file)]) == 0
    det = sk.KeypointDetector(onnx_file)
    assert det.info.viewpoint_bins == 8 and det.info.arch == "lite0"
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    assert [o.name for o in session.get_outputs()] == ["heatmaps", "viewpoint"]
    heat, probs = session.run(None, {"image": np.zeros((2, 3, 64, 64), np.float32)})
    assert heat.shape == (2, 14, 16, 16) and probs.shape == (2, 8)
    assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    image = load_class_renders(root / "test").load_rgb(load_class_renders(root / "test").renders[0])
    (out,) = det.detect(image, [[0, 0, image.shape[1], image.shape[0]]], [1], color="rgb")
    assert out.keypoints.shape == (8, 2) and np.all(np.isfinite(out.keypoints))


def test_a_viewpoint_head_needs_lite0(trained, capsys):
    root, _ = trained
    assert main(["train-classes", "--renders", str(root / "train"), "--out", str(root / "bad"),
                 "--viewpoint-bins", "8", "--steps", "1"]) == 2  # fmt: skip
    assert "viewpoint_bins needs arch lite0" in capsys.readouterr().err
    for bins in ("-1", "361"):
        assert main(["train-classes", "--renders", str(root / "train"), "--out", str(root / "bad"),
                     "--arch", "lite0", "--viewpoint-bins", bins, "--steps", "1"]) == 2  # fmt: skip
        assert "viewpoint_bins" in capsys.readouterr().err
    assert main(["train-classes", "--renders", str(root / "train"), "--out", str(root / "bad"),
                 "--arch", "lite0", "--viewpoint-bins", "8", "--viewpoint-weight", "nan",
                 "--steps", "1"]) == 2  # fmt: skip
    assert "viewpoint_weight" in capsys.readouterr().err
    assert not (root / "bad").exists()


def test_network_has_one_channel_range_per_class(trained):
    root, _ = trained
    det = sk.KeypointDetector(root / "net.onnx")
    assert [(o.id, o.name, o.num_keypoints) for o in det.info.objects] == [(1, "box", 8), (2, "wedge", 6)]
    history = json.loads((root / "net" / "history.json").read_text())
    assert history[-1]["step"] == 3 and set(history[-1]["val"]["objects"]) == {"box", "wedge"}


def test_benchmark_on_held_out_renders(trained, capsys):
    root, cad = trained
    out = root / "bench"
    assert main(["evaluate-classes", "--renders", str(root / "test"), "--cad", str(cad), "--model",
                 str(root / "net.onnx"), "--out", str(out), "--noise", "0", "--drop", "0",
                 "--outliers", "0", "--threads", "1"]) == 0  # fmt: skip
    summary = json.loads((out / "class_benchmark.json").read_text())
    assert summary["held_out_models"] == {"box": ["04"], "wedge": ["04"]}
    assert summary["pca_models"] == {"box": ["01", "02", "03"], "wedge": ["01", "02", "03"]}
    gt = summary["table"]["gt_corrupted"]
    # Exact keypoints, the exact model and K: full perspective recovers the rendered rotation.
    assert gt["cad_fp"]["all"]["median_deg"] < 0.01
    # Weak perspective on perspective renders is close, not exact.
    assert gt["cad_wp"]["all"]["median_deg"] < 5.0
    for row in summary["table"]["network"].values():
        assert np.isfinite(row["all"]["median_deg"]) and row["all"]["n"] == 6
    for name in (
        "table.md",
        "rotation_cdf.png",
        "per_render.json",
        "overlays/box_1.png",
        "overlays/wedge_2.png",
    ):
        assert (out / name).is_file(), name
    assert "paper (PASCAL3D+)" in capsys.readouterr().out
    # A rerun into the same folder with fewer overlays leaves none of the first run's.
    assert main(["evaluate-classes", "--renders", str(root / "test"), "--cad", str(cad), "--model",
                 str(root / "net.onnx"), "--out", str(out), "--overlays", "1"]) == 0  # fmt: skip
    assert sorted(p.name for p in (out / "overlays").iterdir()) == ["box_1.png", "wedge_1.png"]
    files = "class_benchmark.json, per_render.json, rotation_cdf.png, table.md and 2 overlays/*.png"
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote {files} to {out}/"


def test_benchmark_refuses_renders_of_training_models(trained, capsys):
    root, cad = trained
    code = main(["evaluate-classes", "--renders", str(root / "train"), "--cad", str(cad), "--model",
                 str(root / "net.onnx"), "--out", str(root / "leak")])  # fmt: skip
    assert code == 2 and "render the held-out split" in capsys.readouterr().err


def test_predict_class_on_a_render(trained, tmp_path, capsys):
    root, _ = trained
    rs = load_class_renders(root / "test")
    r = rs.renders[0]
    models = tmp_path / "models.json"
    from semkp_rs.class_models import save_class_models
    from semkp_rs.evaluation import held_out_class_models

    save_class_models(models, held_out_class_models(root / "cad", ["box", "wedge"]))
    box = ",".join(f"{v:g}" for v in r.box)
    args = ["predict-class", str(rs.root / r.image), "--box", box, "--class", r.cls, "--model",
            str(root / "net.onnx"), "--class-models", str(models), "--out", str(tmp_path / "p")]  # fmt: skip
    assert main(args) == 0
    assert f"{r.cls}: azimuth" in capsys.readouterr().out
    pose = json.loads((tmp_path / "p" / f"{r.image[7:-4]}_{r.cls}.json").read_text())
    R = np.asarray(pose["R"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    # With K: full perspective, the viewpoint still the one seen along the ray.
    K = f"{r.K[0, 0]},{r.K[1, 1]},{r.K[0, 2]},{r.K[1, 2]}"
    assert main([*args, "--K", K]) == 0
    assert "(fp, " in capsys.readouterr().out
    assert main([*args[:4], "--class", "sofa", *args[6:]]) == 2
    assert "no class 'sofa'" in capsys.readouterr().err


def test_metadata_naming_azimuth_bins_without_the_output_is_refused(trained, tmp_path):
    """A file whose metadata promises a viewpoint head the graph lacks is not loaded (the cue
    would read a missing output)."""
    import onnx

    from semkp_rs.model_info import METADATA_KEY, KeypointModelInfo

    root, _ = trained
    proto = onnx.load(str(root / "net.onnx"))  # the hourglass: heatmaps only
    entry = next(p for p in proto.metadata_props if p.key == METADATA_KEY)
    info = KeypointModelInfo.from_json(entry.value)
    from dataclasses import replace

    entry.value = replace(info, viewpoint_bins=8).to_json()
    forged = tmp_path / "forged.onnx"
    onnx.save(proto, str(forged))
    with pytest.raises(sk.ModelFileError, match="azimuth bins"):
        sk.KeypointDetector(forged)
    entry.value = entry.value.replace('"viewpoint_bins": 8', '"viewpoint_bins": -3')
    onnx.save(proto, str(forged))
    with pytest.raises(sk.ModelFileError, match="viewpoint_bins"):
        sk.KeypointDetector(forged)
