"""The --device option: names become torch devices in one place; a GPU asked for where
there is none is refused in one line that says what to pass instead."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.device import resolve_device
from perception.estimator import PoseEstimator
from perception.shipped import SHIPPED_CHECKPOINT

ROOT = Path(__file__).resolve().parents[2]
NO_GPU = not torch.cuda.is_available()


def test_cpu_and_auto_resolve():
    assert resolve_device("cpu") == torch.device("cpu")
    expected = torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu")
    assert resolve_device("auto") == expected


@pytest.mark.skipif(not NO_GPU, reason="this machine has a CUDA GPU")
def test_cuda_without_a_gpu_is_refused():
    with pytest.raises(ValueError, match="--device cuda: this machine has no CUDA GPU .* pass"):
        resolve_device("cuda")


def test_an_unknown_device_is_refused():
    with pytest.raises(ValueError, match="unknown device 'gpu'; expected one of"):
        resolve_device("gpu")


def test_the_device_module_loads_no_torch():
    code = "import sys, perception.device; assert 'torch' not in sys.modules"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr


def test_an_estimator_on_the_cpu_device_estimates_as_the_default_one():
    points = np.random.default_rng(0).normal(size=(300, 3)) * [0.03, 0.02, 0.05] + [0, 0, 0.7]
    default = PoseEstimator.from_checkpoint(SHIPPED_CHECKPOINT)
    placed = PoseEstimator.from_checkpoint(SHIPPED_CHECKPOINT, device=resolve_device("auto"))
    assert default.device == torch.device("cpu")
    a, b = (
        e.estimate(points, "can", num_candidates=8, generator=torch.Generator().manual_seed(1))
        for e in (default, placed)
    )
    # The same draws on any device (CPU generators); on a GPU the floats differ slightly.
    tolerance = 0.0 if placed.device.type == "cpu" else 1e-3
    assert np.allclose(a.samples_T_cam_obj, b.samples_T_cam_obj, atol=tolerance, rtol=0)
    assert np.allclose(a.size, b.size, atol=tolerance, rtol=0)
