"""The optimised inference path of the detector against the plain one (``simvis.detect.reference``): the same
pillars and point subset to the bit, the canvas to float32 round-off and no farther from its float64 value, the
BatchNorms folded into the convolutions to round-off, the same detections to 1e-5, on simulated HDL-64E frames
with the committed models (whose pillars near the sensor hold more than the 16-point cap)."""

import numpy as np
import pytest
import torch

from simvis.detect import Detector
from simvis.detect.pillars import CAP_SEED, cap_points, pillar_indices, point_features, unique_keys
from simvis.detect.reference import reference_detect, reference_encode
from simvis.lidar import scan
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _clouds(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        scene = random_highway_scene(rng, int(rng.integers(5, 30)), extent=70.0)
        occ = np.array([[30.0, 9.0, 3.0, 8.0, 4.0, 6.0, 0.0]])  # a building beside the road: points, no label
        out.append(torch.from_numpy(scan(scene, DEFAULT_SENSOR, occluders=occ, rng=rng).points.astype(np.float32)))
    return out


@pytest.fixture(scope="module")
def clouds():
    return _clouds(6)


@pytest.mark.parametrize("model", ["simvis/data/detector.pt", "models/detector_mixed.pt"])
def test_predict_equals_the_plain_forward_pass(model, clouds):
    det = Detector.load(model)
    found = 0
    for c in clouds:
        ref = reference_detect(det.model, [c])[0]
        out = det.predict(c.numpy(), visibility="head")
        assert np.array_equal(out["labels"], ref["labels"])
        # float32 round-off of channels-last convolutions: ~1e-6 relative (a 9.9 m truck length: 1.1e-5 m)
        np.testing.assert_allclose(out["boxes"], ref["boxes"], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(out["scores"], ref["scores"], rtol=0, atol=1e-5)
        np.testing.assert_allclose(out["visibility"], ref["visibility"], rtol=0, atol=1e-5)
        found += int((out["scores"] > 0.3).sum())
    assert found > 20  # real detections, not an empty comparison


def _exact_canvas(enc, batch):
    """The pillar layer in float64 (BN with its running statistics, ReLU, max per pillar) on the float32 pillars
    and point subset: the value both the model's path and the plain pass round."""
    cfg = enc.config
    nx, ny = cfg.grid_size
    pts, keys, cells = pillar_indices(batch, cfg)
    canvas = torch.zeros(len(batch) * ny * nx, cfg.vfe_channels, dtype=torch.float64)
    if len(pts):
        uniq, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
        keep = cap_points(inverse, counts, cfg.max_points_per_pillar)
        pts, cells, inverse, counts = pts[keep], cells[keep], inverse[keep], counts.clamp(max=cfg.max_points_per_pillar)
        f = point_features(pts.double(), inverse, counts, cells, cfg)
        n = enc.norm
        h = (f @ enc.linear.weight.double().T - n.running_mean.double()) * (
            n.weight.double() / torch.sqrt(n.running_var.double() + n.eps)) + n.bias.double()
        h = torch.relu(h)
        canvas[uniq] = h.new_zeros(len(uniq), h.shape[1]).scatter_reduce(
            0, inverse[:, None].expand(-1, h.shape[1]), h, reduce="amax", include_self=False)
    return canvas.view(len(batch), ny, nx, -1).permute(0, 3, 1, 2)


def test_encoder_is_as_close_to_the_float64_value_as_the_plain_scatter(clouds):
    """The model's encoder computes the pillar layer from offsets to the pillar centre, without the features;
    its canvas is the plain scatter's to float32 round-off, and no farther from the float64 value."""
    enc = Detector.load("models/detector_mixed.pt").model.encoder
    keys = pillar_indices(clouds[:1], enc.config)[1]
    assert int(torch.unique(keys, return_counts=True)[1].max()) > enc.config.max_points_per_pillar  # capped
    with torch.inference_mode():
        for batch in ([clouds[0]], clouds[1:4], [torch.zeros(0, 3), clouds[4]]):
            out = enc(batch)
            assert out.is_contiguous(memory_format=torch.channels_last)  # handed to the backbone as it is
            ref, exact = reference_encode(enc, batch), _exact_canvas(enc, batch)
            scale = float(exact.abs().max())
            err_out, err_ref = float((out.double() - exact).abs().max()), float((ref.double() - exact).abs().max())
            assert err_ref > 0 and err_out <= err_ref  # measured: 0.8x the plain pass's error
            assert err_out <= 1e-5 * scale  # float32 round-off (eps 1.2e-7) of sums of terms up to ~70 m
            assert torch.equal(out != 0, ref != 0) or float((out - ref).abs().max()) <= 1e-5 * scale


def test_folded_batchnorm_equals_convolution_then_batchnorm():
    """``fold_batchnorm`` (eval) against the layers one after the other, with a conv bias, a transposed conv and
    a layer that is not folded; and the backbone in eval mode against the plain one on a real canvas."""
    from torch import nn

    from simvis.detect.network import fold_batchnorm
    from simvis.detect.reference import reference_backbone

    torch.manual_seed(0)
    layers = nn.Sequential(nn.Conv2d(4, 6, 3, stride=2, padding=1, bias=True), nn.BatchNorm2d(6), nn.ReLU(),
                           nn.ConvTranspose2d(6, 5, 2, stride=2, bias=False), nn.BatchNorm2d(5), nn.ReLU(),
                           nn.Conv2d(5, 3, 1))
    for m in layers:
        if isinstance(m, nn.BatchNorm2d):  # running statistics that are not the identity
            m.running_mean.uniform_(-1, 1), m.running_var.uniform_(0.5, 2), m.weight.data.uniform_(-2, 2)
            m.bias.data.uniform_(-1, 1)
    layers.eval()
    folded = fold_batchnorm(layers)
    assert [type(m).__name__ for m in folded] == ["Conv2d", "ReLU", "ConvTranspose2d", "ReLU", "Conv2d"]
    x = torch.randn(2, 4, 16, 12)
    with torch.inference_mode():
        want, got = layers(x), folded(x)
    assert got.shape == want.shape == (2, 3, 16, 12)
    np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=0, atol=1e-5 * float(want.abs().max()))

    det = Detector.load("models/detector_mixed.pt")
    with torch.inference_mode():
        canvas = det.model.encoder([_clouds(1, seed=9)[0]])
        plain, mine = reference_backbone(det.model.backbone, canvas), det.model.eval().backbone(canvas)
    np.testing.assert_allclose(mine.numpy(), plain.numpy(), rtol=0, atol=1e-5 * float(plain.abs().max()))
    assert "folded" not in " ".join(det.model.state_dict())  # the folded copies are not part of the checkpoint


def test_the_folded_copies_follow_new_weights(clouds):
    """The cached folded layers are rebuilt after ``load_state_dict`` in eval mode and after training mode."""
    a, b = Detector.load("models/detector_mixed.pt"), Detector.load("models/detector_mixed_seed1.pt")
    c = clouds[0].numpy()
    want_b, first_a = b.predict(c)["scores"], a.predict(c)["scores"]  # a's cache is now built
    assert len(want_b) != len(first_a) or not np.allclose(want_b, first_a)  # two different models
    a.model.load_state_dict(b.model.state_dict())  # still in eval mode
    np.testing.assert_array_equal(a.predict(c)["scores"], want_b)
    with torch.no_grad():  # an edit through training mode (what an optimiser step does)
        a.model.train()
        for p in a.model.backbone.parameters():
            p.mul_(0.5)
    assert not np.array_equal(a.predict(c)["scores"], want_b)
    import pickle  # the model still pickles (the hook is a module-level function), and its copy predicts alike

    a.model.eval()
    again = pickle.loads(pickle.dumps(a.model))
    from simvis.detect import Detector as D

    np.testing.assert_array_equal(D(a.config, again).predict(c)["scores"], a.predict(c)["scores"])


def test_inference_priority_is_the_seeded_draw_of_every_length():
    """The cached priorities equal a fresh seeded draw of that length (torch fills it element by element), also
    after the cache has grown."""
    from simvis.detect import pillars

    for n in (1, 7, 1000, 131_073, 300_001, 50):
        fresh = torch.rand(n, generator=torch.Generator().manual_seed(CAP_SEED))
        assert torch.equal(pillars.inference_priority(n), fresh), n
    assert len(pillars.inference_priority(10)) == 10


def test_unique_keys_equals_torch_unique_and_names_a_bad_key():
    keys = torch.from_numpy(np.random.default_rng(3).integers(0, 500, 3000))
    for mine, theirs in zip(unique_keys(keys, 500), torch.unique(keys, return_inverse=True, return_counts=True)):
        assert torch.equal(mine, theirs)
    with pytest.raises(ValueError, match="a key is 500, outside"):
        unique_keys(torch.tensor([3, 500]), 500)


def test_cap_points_equals_the_rank_by_one_full_sort():
    """The definition: rank within the pillar by a random priority (one sort of every point)."""
    rng = np.random.default_rng(4)
    inverse = torch.from_numpy(rng.integers(0, 40, 2000))
    counts = torch.bincount(inverse)
    for cap in (1, 16, 60, 200):
        prio = torch.rand(len(inverse), generator=torch.Generator().manual_seed(CAP_SEED))
        order = torch.argsort(inverse.to(torch.float64) + prio.to(torch.float64) * 0.5)
        rank = torch.empty_like(inverse)
        rank[order] = torch.arange(len(inverse)) - (torch.cumsum(counts, 0) - counts)[inverse[order]]
        assert torch.equal(cap_points(inverse, counts, cap), rank < cap)
    torch.manual_seed(1)
    a = cap_points(inverse, counts, 16, shuffle=True)
    torch.manual_seed(1)
    assert torch.equal(a, cap_points(inverse, counts, 16, shuffle=True))
    assert not torch.equal(a, cap_points(inverse, counts, 16))  # training draws a fresh subset


def test_predict_batch_equals_the_plain_forward_pass_frame_by_frame(clouds):
    det = Detector.load("simvis/data/detector.pt")
    outs = det.predict_batch([c.numpy() for c in clouds[:3]], visibility="none")
    for out, ref in zip(outs, reference_detect(det.model, clouds[:3], skip=("vis",))):
        assert "visibility" not in out and np.array_equal(out["labels"], ref["labels"])
        np.testing.assert_allclose(out["boxes"], ref["boxes"], rtol=1e-5, atol=1e-5)


def test_detections_difference_matches_by_position_and_flags_a_changed_set():
    from simvis.detect.timing import detections_difference

    p = {"boxes": np.array([[10.0, 0, 0, 4, 2, 1.5, 0], [30.0, 3, 0, 12, 2.5, 3.8, 0]]), "labels": np.array([0, 1]),
         "scores": np.array([0.6, 0.5]), "visibility": np.array([1.0, 0.5])}
    q = {k: v.copy() for k, v in p.items()}
    q["boxes"][1, 3] += 12e-5  # 1e-5 relative on a 12 m truck
    r = detections_difference(p, q)
    assert r["same"] and not r["reordered"] and r["box_rel"] == pytest.approx(1e-5, rel=1e-3)
    q["labels"][1] = 0
    assert not detections_difference(p, q)["same"]


def test_bench_script_writes_its_table_and_json(tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    from simvis.detect import DetectorConfig
    from simvis.lidar import VLP16
    from simvis.lidar_dataset import make_frame, write_shard

    root = Path(__file__).resolve().parents[1]
    fr = [make_frame([[15.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]], [0], pattern=VLP16, rng=i) for i in range(2)]
    write_shard(tmp_path / "shards" / "highway-fast-v0_d2_s7.npz", fr, meta={"seed": 7})
    tiny = {"vfe_channels": 8, "backbone_layers": [1, 1, 1], "backbone_channels": [8, 16, 16],
            "upsample_channels": [8, 8, 8], "head_channels": 16, "head_hidden": 8}
    Detector(DetectorConfig.from_dict({**DetectorConfig().to_dict(), **tiny})).save(tmp_path / "m.pt")
    r = subprocess.run([sys.executable, str(root / "scripts" / "bench_detector.py"), "--model", str(tmp_path / "m.pt"),
                        "--data", str(tmp_path / "shards"), "--min-seed", "5", "--frames", "2", "--passes", "2", "--out",
                        str(tmp_path / "b.json")], cwd=root, capture_output=True, text=True,
                       env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "| Detector.predict |" in r.stdout and "plain (reference)" in r.stdout
    out = json.loads((tmp_path / "b.json").read_text())
    m = out["models"][str(tmp_path / "m.pt")]
    assert m["frames"] == 2 and m["same_detections_frames"] == 4 and out["target_ms"] == 25.0
    assert len(m["pass_cpu_ms_medians"]) == 2
    assert set(m["stages_cpu_ms"]) == set(m["plain_stages_cpu_ms"]) == {"input check", "encoder", "backbone",
                                                                      "heads and decode", "total"}


def test_max_pool3x3_equals_torch_max_pool_with_ties_and_edges():
    from torch.nn import functional as F

    from simvis.detect.decode import max_pool3x3

    g = torch.Generator().manual_seed(5)
    for shape in ((1, 3, 36, 120), (2, 1, 1, 1), (1, 2, 4, 1)):
        x = torch.randint(0, 4, shape, generator=g).float() / 4  # many ties, as on a flat heatmap
        assert torch.equal(max_pool3x3(x), F.max_pool2d(x, 3, stride=1, padding=1)), shape
