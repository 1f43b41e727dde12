"""The SECOND-style voxel backbone (simvis.detect.voxel): config, MeanVFE by hand, the same heads as the pillar
model, training through Detector / Trainer (the backward pass spconv cannot run on CPU), save / load."""

import numpy as np
import pytest
import torch

from simvis.detect import Detector, DetectorConfig, PillarNet
from simvis.detect.network import BEVDetectorNet, build_network
from simvis.detect.residual import ResidualConfig
from simvis.detect.synthetic import synthetic_frame
from simvis.detect.training import Trainer, prepare_frames
from simvis.detect.voxel import VoxelNet, mean_voxel_features, voxel_grid

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# a small grid and network so that the tests run in seconds (as tests/test_detect_model.py)
TINY = dict(
    point_range=(-12.8, -6.4, -1.0, 12.8, 6.4, 4.0), pillar_size=(0.4, 0.4), vfe_channels=16,
    backbone_layers=(1, 1, 1), backbone_channels=(16, 24, 32), upsample_channels=(16, 16, 16),
    head_channels=24, head_hidden=16, encoder="voxel", voxel_height=1.0, voxel_channels=(8, 8),
)


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    return [synthetic_frame(rng, 4, extent=11.0, ground_points=600) for _ in range(n)]


def test_config_names_bad_voxel_values():
    with pytest.raises(ValueError, match="encoder"):
        DetectorConfig(encoder="sparse")
    with pytest.raises(ValueError, match="voxel_height"):
        DetectorConfig(voxel_height=0.3)  # 5 m of z range is not a whole number of 0.3 m layers
    with pytest.raises(ValueError, match="voxel_channels"):
        DetectorConfig(voxel_channels=())
    cfg = DetectorConfig(encoder="voxel")
    assert DetectorConfig.from_dict(cfg.to_dict()) == cfg and voxel_grid(cfg) == (240, 72, 10)


def test_mean_voxel_features_by_hand():
    cfg = DetectorConfig(**TINY)
    # two points in the voxel x [0, 0.4), y [0, 0.4), z [0, 1) (index x 32, y 16, z 1), one in another frame
    pts = torch.tensor([[0.1, 0.1, 0.25], [0.3, 0.1, 0.75]])
    v = mean_voxel_features([pts, torch.tensor([[-12.7, -6.3, -0.9]]), torch.zeros((0, 3))], cfg)
    assert tuple(v.shape) == (3, 4, 5, 32, 64)
    np.testing.assert_allclose(v[0, :, 1, 16, 32].numpy(), [0.0, -0.25, 0.0, np.log(3.0)], atol=1e-6)
    assert int((v[0, 3] > 0).sum()) == 1  # one occupied voxel
    np.testing.assert_allclose(v[1, :, 0, 0, 0].numpy(), [-0.25, -0.25, -0.4, np.log(2.0)], atol=1e-6)
    assert float(v[2].abs().sum()) == 0.0


def test_same_heads_and_maps_as_the_pillar_model():
    vox = DetectorConfig(**TINY)
    pil = vox.replace(encoder="pillar")
    pts = [torch.from_numpy(f["points"][:, :3].astype(np.float32)) for f in _frames(2)]
    mv, mp = VoxelNet(vox).eval()(pts), PillarNet(pil).eval()(pts)
    assert {k: tuple(v.shape) for k, v in mv.items()} == {k: tuple(v.shape) for k, v in mp.items()}
    assert isinstance(build_network(vox), VoxelNet) and isinstance(build_network(pil), PillarNet)
    with pytest.raises(ValueError, match="encoder"):
        VoxelNet(pil)
    # the height is strided away: 5 layers -> 3 after one stride-2 stage, folded into the channels
    assert VoxelNet(vox).encoder.out_depth == 3


def test_one_network_class_for_both_encoders_with_the_checkpoint_layout():
    # both networks are BEVDetectorNet: encoder, then the same backbone and heads (the checkpoints' key layout)
    vox = DetectorConfig(**TINY)
    kv, kp = (list(build_network(c).state_dict()) for c in (vox, vox.replace(encoder="pillar")))
    assert isinstance(VoxelNet(vox), BEVDetectorNet) and isinstance(PillarNet(vox.replace(encoder="pillar")), BEVDetectorNet)
    for keys in (kv, kp):
        parts = [k.split(".")[0] for k in keys]
        assert parts == sorted(parts, key=["encoder", "backbone", "head"].index)  # built in this order
    assert [k for k in kv if not k.startswith("encoder.")] == [k for k in kp if not k.startswith("encoder.")]
    assert {k.split(".")[1] for k in kv if k.startswith("encoder.")} == {"middle", "compress"}
    # the shared to_dict / from_dict names the config class it reads
    with pytest.raises(ValueError, match="^DetectorConfig: unknown keys \\['bins'\\]"):
        DetectorConfig.from_dict({**vox.to_dict(), "bins": 3})
    with pytest.raises(ValueError, match="^ResidualConfig: unknown keys \\['bins'\\]"):
        ResidualConfig.from_dict({"bins": 3})
    assert ResidualConfig.from_dict(ResidualConfig(hidden=(8, 4)).to_dict()) == ResidualConfig(hidden=(8, 4))


def test_eval_folded_conv2d_path_equals_the_dense_conv3d_stages():
    # inference computes each Conv3d as one Conv2d over the layers it reads; the same values as the plain
    # Conv3d -> BN -> ReLU stages (training's path) up to float32 round-off, batch of two, random BN statistics
    torch.manual_seed(3)
    cfg = DetectorConfig(**{**TINY, "voxel_height": 0.5, "voxel_channels": (8, 8, 16)})  # 10 layers -> 5 -> 3
    enc = VoxelNet(cfg).encoder.eval()
    for m in enc.middle:
        if isinstance(m, torch.nn.BatchNorm3d):
            m.running_mean.uniform_(-0.5, 0.5), m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5), m.bias.data.uniform_(-0.3, 0.3)
    pts = [torch.from_numpy(f["points"][:, :3].astype(np.float32)) for f in _frames(2, seed=4)]
    with torch.no_grad():
        v = mean_voxel_features(pts, cfg)
        dense, folded = enc.middle(v), enc.folded_middle(v)
        assert folded.shape == dense.shape == (2, 16, 3, 32, 64)
        assert float(dense.abs().max()) > 0.1 and float((dense == 0).float().mean()) > 0.05  # ReLU active
        torch.testing.assert_close(folded, dense, rtol=1e-5, atol=1e-5)
        # the eval forward takes the folded path
        enc.folded_middle = lambda x: torch.full_like(dense, 7.0)
        assert torch.equal(enc(pts), enc.compress(torch.full((2, 16 * 3, 32, 64), 7.0)))


def _trained(steps):
    torch.manual_seed(0)
    cfg = DetectorConfig(**TINY)
    frames = prepare_frames(_frames(2), cfg)
    tr = Trainer(cfg, frames, iters=steps, batch_size=2, lr=3e-3, flip=False, max_rotation=0.0)
    stem = tr.detector.model.encoder.middle[0].weight.detach().clone()
    for _ in range(steps):
        tr.step()
    return tr, stem


def test_a_training_step_reaches_the_voxel_stem():
    """The backward pass runs through the 3D convolutions (what spconv cannot do on this CPU stack); the fast
    twin of the slow test below."""
    tr, stem = _trained(2)
    grad_moved = tr.detector.model.encoder.middle[0].weight
    assert not torch.equal(stem, grad_moved)
    assert all(np.isfinite(h["loss"]) for h in tr.history)


@pytest.mark.slow
def test_training_steps_lower_the_loss():
    tr, _ = _trained(20)
    first, last = tr.history[0]["loss"], np.mean([h["loss"] for h in tr.history[-4:]])
    assert last < 0.7 * first


def test_detector_save_load_predict_round_trip(tmp_path):
    torch.manual_seed(0)
    cfg = DetectorConfig(**TINY, score_threshold=0.0, top_k=10)
    det = Detector(cfg)
    assert isinstance(det.model, VoxelNet)
    det.save(tmp_path / "v.pt")
    back = Detector.load(tmp_path / "v.pt")
    assert isinstance(back.model, VoxelNet) and back.config == cfg
    pts = _frames(1)[0]["points"]
    a, b = det.predict(pts), back.predict(pts)
    assert a["boxes"].shape == (10, 7)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
