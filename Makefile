# simvis: `make demo` and `make test` each set everything up on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
RAY_STAMP := $(VENV)/.installed-ray

.PHONY: demo test test-slow lint bench bench-env bench-lidar bench-scenarios dataset study detector calibration clean-venv

# uv (from PyPI, into the venv) installs the rest, keeping the torch installed first: parallel downloads and
# byte-compiling (pip compiles one file at a time). Fresh venv, this machine: '.[all,dev]' 288 s with uv vs
# 1081 s with pip (load ~20); the whole install 84 CPU-s vs 120. pip when uv cannot be installed or fails.
DEV_EXTRAS := '.[all,dev]'
RAY_EXTRAS := '.[all,dev,ray]'
define install
$(PY) -m pip install --quiet uv && $(VENV)/bin/uv pip install --quiet --python $(PY) --compile-bytecode -e $(1) \
	|| $(PY) -m pip install --quiet -e $(1)
endef

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, so no dependency pulls a multi-GB CUDA build
	$(PY) -m pip install --quiet torch==2.13.0
	$(call install,$(DEV_EXTRAS))
	touch $(STAMP)

demo: $(STAMP)
	$(PY) scripts/demo.py

# the slow tests also exercise the optional Ray backends (study, PPO grid) against a local ray.init()
$(RAY_STAMP): $(STAMP)
	$(call install,$(RAY_EXTRAS))
	touch $(RAY_STAMP)

# numba compiles every cached kernel once, into its cache, before the two test workers start (each would
# otherwise compile them for itself, and so would each docs page's interpreter: in a fresh clone the envs.md page
# took 25.8 CPU-s and test_record_video_writes_gif 27.7, against 4 and 0.8 with the cache). Two processes, one
# per core: probe_visibility (~21 CPU-s from an empty cache at load 2.8) beside visibility, interpenetrating boxes,
# the KITTI matcher, the lidar road-visibility map's two kernels (envs.lidar_road_visibility: ~23 CPU-s) and the
# fast traffic's closest-lane search (envs.fast_traffic).
WARM_BOXES := b = np.array([[5., 0, 0, 4, 2, 1.5, 0], [9, 0, 0, 4, 2, 1.5, 0]])
WARM_LIDAR := from envs.lidar_road_visibility import lidar_probe_visibility as lpv, ray_range_grid; \
	from simvis.lidar import VLP16, scan; o = np.array([0., 0, 1.8]); \
	lpv(b, o, ray_range_grid(scan(b, o, pattern=VLP16, noise_std=0, drop_prob=0), VLP16, o), VLP16)
WARM_TRAFFIC := from envs.fast_traffic import closest_lanes_kernel as clk; \
	clk(np.zeros((1, 2)), np.zeros(1), True, np.zeros(1, np.int64), np.ones((1, 11)), np.zeros((1, 1)))
WARM_NUMBA := $(PY) -c "import numpy as np, simvis; from simvis.detect.kitti import frame_statistics; $(WARM_BOXES); \
	simvis.visibility(b, np.zeros(3)); simvis.visibility(b + [[0.] * 7, [-3.5, 0.5, 0, 0, 0, 0, 0.5]], np.zeros(3)); \
	frame_statistics(np.ones((1, 1)), np.ones(1), np.zeros(1, int), 0.5, None); $(WARM_LIDAR); $(WARM_TRAFFIC)" & warm=$$!; \
	$(PY) -c "import numpy as np, simvis; $(WARM_BOXES); simvis.probe_visibility(b[:1], np.zeros(3), occluders=b[1:])" \
	&& wait $$warm

# --timeout: a hung test fails with its stack instead of blocking the run for ever (pytest-timeout, dev extra);
# far above the slowest test (about 20 s in make test, a few minutes in make test-slow on a loaded machine)
test: $(STAMP)
	$(PY) -m ruff check .
	$(VENV)/bin/lint-imports
	$(WARM_NUMBA)
	$(PY) -m pytest -q -n 2 --durations=15 --timeout=900

# both cores; worksteal: an idle worker takes queued tests from the busy one, so the long ones (the 50-seed
# fast-traffic chunks, the PPO and study command lines) do not queue behind each other on one worker
test-slow: $(RAY_STAMP)
	$(WARM_NUMBA)
	$(PY) -m pytest -q -m slow -n 2 --dist worksteal --durations=30 --timeout=1800

lint: $(STAMP)
	$(PY) -m ruff check .

bench: $(STAMP)
	$(PY) scripts/bench_visibility.py

bench-env: $(STAMP)
	nice -n 10 $(PY) scripts/bench_env.py

bench-lidar: $(STAMP)
	nice -n 10 $(PY) scripts/bench_lidar.py --closed-loop

# IDM+MOBIL under oracle and occluded perception on each occlusion scenario, 200 episodes per arm (resumable)
bench-scenarios: $(STAMP)
	nice -n 10 $(PY) scripts/bench_scenarios.py --episodes 200

# the powered study (docs/study.md, "Cost": days here; run it in parts merged with --add-to): merged into
# results/study (the arms it runs replace theirs there), and continued where a Ctrl-C or a crash stopped it
study: $(STAMP)
	nice -n 10 $(PY) scripts/compare_planners.py --full --out results/study --add-to results/study --resume

dataset: $(STAMP)
	nice -n 10 $(PY) scripts/make_lidar_dataset.py

# trains the detector with and without the visibility head on the dataset, then evaluates both (about 20-40 min)
detector: $(STAMP)
	nice -n 10 $(PY) scripts/train_detector.py --threads 1 --export simvis/data/detector.pt
	nice -n 10 $(PY) scripts/evaluate_detector.py --threads 1

# the calibrated perception's table from the shipped detector's evaluation
calibration: $(STAMP)
	nice -n 10 $(PY) scripts/calibrate_perception.py

clean-venv:
	rm -rf $(VENV)
