"""NeRF-synthetic loading, its errors, and the `train` command end to end on the two-view hotdog fixture."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import OpenImageIO as oiio
import pytest

import splatray as sr
from splatray.cli import main
from splatray.datasets import load_nerf_synthetic


@pytest.fixture
def hotdog(data_dir, tmp_path):
    """A writable copy of the two-view fixture (tests must never modify the shared data)."""
    folder = tmp_path / "hotdog"
    shutil.copytree(data_dir / "hotdog_dummy", folder)
    return folder


def test_loads_views_over_the_background(data_dir):
    views = load_nerf_synthetic(data_dir / "hotdog_dummy", "train", background=(0, 1, 0))
    assert len(views) == 2
    document = json.loads((data_dir / "hotdog_dummy" / "transforms_train.json").read_text())
    view = views[0]
    assert view.image.shape == (200, 200, 3) and view.image.dtype == np.float32
    assert view.camera.fov_x_deg == pytest.approx(math.degrees(document["camera_angle_x"]))
    np.testing.assert_allclose(view.camera.matrix, document["frames"][0]["transform_matrix"])
    # The corner is empty: the background shows.
    np.testing.assert_allclose(view.image[0, 0], (0, 1, 0), atol=1e-6)


def _edit_transforms(folder, edit) -> None:
    path = folder / "transforms_train.json"
    document = json.loads(path.read_text())
    edit(document)
    path.write_text(json.dumps(document))


def test_corrupt_json_names_the_file(hotdog):
    (hotdog / "transforms_train.json").write_text('{"camera_angle_x": 0.7, "frames": [')
    with pytest.raises(ValueError, match=r"transforms_train\.json: not valid JSON"):
        load_nerf_synthetic(hotdog)


def test_missing_field_names_it(hotdog):
    _edit_transforms(hotdog, lambda d: d.pop("camera_angle_x"))
    with pytest.raises(ValueError, match=r"transforms_train\.json: field 'camera_angle_x'"):
        load_nerf_synthetic(hotdog)


def test_missing_image_names_it(hotdog):
    (hotdog / "train" / "r_1.png").unlink()
    with pytest.raises(ValueError, match=r"transforms_train\.json: frame 1: image '\./train/r_1' not found"):
        load_nerf_synthetic(hotdog)


def test_mismatched_image_sizes_name_the_image(hotdog):
    image = oiio.ImageBuf(str(hotdog / "train" / "r_1.png"))
    small = oiio.ImageBufAlgo.resize(image, roi=oiio.ROI(0, 100, 0, 100, 0, 1, 0, 4))
    assert small.write(str(hotdog / "train" / "r_1.png"), "uint8")
    with pytest.raises(ValueError, match=r"r_1\.png: image is 100x100, the split's first image is 200x200"):
        load_nerf_synthetic(hotdog)


def test_bad_matrix_names_the_frame(hotdog):
    _edit_transforms(hotdog, lambda d: d["frames"][0].update(transform_matrix=[[1, 0], [0, 1]]))
    with pytest.raises(ValueError, match=r"frame 0: 'transform_matrix' is not a finite 4x4 matrix"):
        load_nerf_synthetic(hotdog)


def test_missing_transforms_file(tmp_path):
    with pytest.raises(ValueError, match=r"transforms_train\.json: no such file"):
        load_nerf_synthetic(tmp_path)


def test_train_command_writes_outputs(data_dir, tmp_path, capsys):
    out = tmp_path / "run"
    common = [str(data_dir / "hotdog_dummy"), "--out", str(out), "--patch", "24", "--quiet"]
    assert main(["train", *common, "--iterations", "6", "--checkpoint-every", "3"]) == 0
    for name in ("checkpoint.npz", "point_cloud.ply", "eval.json"):
        assert (out / name).is_file(), name
    scores = json.loads((out / "eval.json").read_text())
    assert set(scores) >= {"psnr", "ssim", "gaussians", "train_seconds"} and scores["iterations"] == 6
    assert len(sr.load(out / "point_cloud.ply")) == scores["gaussians"]


def _final_state(out) -> tuple[dict, dict]:
    """The arrays (parameters, Adam's moments, densification statistics) and the metadata, training time left
    out, of the checkpoint that a run leaves in `out`."""
    with np.load(out / "checkpoint.npz") as archive:
        arrays = {name: archive[name] for name in archive.files if name != "meta"}
        meta = json.loads(archive["meta"].tobytes())
    meta.pop("seconds")
    return arrays, meta


def _events(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def test_train_command_resume_continues_the_stopped_run(data_dir, tmp_path, monkeypatch, capsys):
    """SIGTERM at iteration 4 of 10 stops the run with its checkpoint (exit 130); --resume runs the other 6 from
    it and ends bit-exactly where the uninterrupted run ends; a fresh start of the resuming command does not."""
    import os
    import signal

    from splatray.train.trainer import Trainer

    def train(out, *extra):
        return main(["train", str(data_dir / "hotdog_dummy"), "--out", str(out), "--patch", "24", "--iterations",
                     "10", "--progress", "json", *extra])

    assert train(tmp_path / "uninterrupted") == 0
    expected_arrays, expected_meta = _final_state(tmp_path / "uninterrupted")
    assert expected_meta["iteration"] == 10

    step = Trainer.step

    def step_then_terminate_at_4(self):
        result = step(self)
        if self.iteration == 4:
            os.kill(os.getpid(), signal.SIGTERM)
        return result
    monkeypatch.setattr(Trainer, "step", step_then_terminate_at_4)
    out = tmp_path / "stopped"
    capsys.readouterr()
    assert train(out) == 130
    assert _events(capsys.readouterr().out)[-1] == {"event": "cancelled", "iteration": 4,
                                                    "checkpoint": str(out / "checkpoint.npz")}
    monkeypatch.setattr(Trainer, "step", step)

    # The resumed run keeps the checkpoint's settings: the seed given here would change a fresh start.
    assert train(out, "--resume", "--seed", "1") == 0
    started = [e for e in _events(capsys.readouterr().out) if e["event"] == "start"]
    assert started[0]["iteration"] == 4
    arrays, meta = _final_state(out)
    assert meta == expected_meta and arrays.keys() == expected_arrays.keys()
    for name, value in expected_arrays.items():
        np.testing.assert_array_equal(arrays[name], value, err_msg=name)
    assert json.loads((out / "eval.json").read_text())["iterations"] == 10

    assert train(tmp_path / "fresh", "--seed", "1") == 0
    fresh, _ = _final_state(tmp_path / "fresh")
    assert not np.array_equal(fresh["param_means"], expected_arrays["param_means"])


def test_train_command_reports_a_bad_dataset(tmp_path, capsys):
    assert main(["train", str(tmp_path), "--out", str(tmp_path / "run"), "--quiet"]) == 1
    assert "transforms_train.json: no such file" in capsys.readouterr().err
