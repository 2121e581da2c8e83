"""Data parallelism: a 2-device CPU mesh follows the 1-device loss trajectory.

Runs in a subprocess because the host platform's device count is fixed when JAX starts. Matching
trajectories also show that batch-norm statistics are global over the batch: per-device statistics
(the original nn.DataParallel behaviour) would normalise each half with its own mean and differ.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jaxshift.parallel import ParallelConfig, make_data_parallel

REPO = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from jaxshift import model
    from jaxshift.optim import OptimConfig, make_sgd, trainable_names
    from jaxshift.parallel import ParallelConfig, make_data_parallel, to_host
    from jaxshift.steps import make_train_step

    assert len(jax.devices()) == 2, jax.devices()
    config = model.ModelConfig(num_classes=3, num_joints=12)
    params0, state0 = model.init(jax.random.key(0), config)
    sgd = make_sgd(OptimConfig(lr=0.1), params0, trainable_names(params0, ["l10", "fc"]))
    step = make_train_step(config, sgd, donate=False)
    rng = np.random.default_rng(0)
    batches = [(rng.normal(size=(4, 1, 8, 12, 3)).astype(np.float32), rng.integers(0, 3, 4).astype(np.int32))
               for _ in range(4)]
    report = {}
    for devices in (1, 2):
        parallel = make_data_parallel(ParallelConfig(devices=devices))
        params, state = parallel.replicate(params0), parallel.replicate(state0)
        opt_state = parallel.replicate(sgd.init(params0))
        losses = []
        for x, labels in batches:
            batch = parallel.place_batch(x, labels, np.ones(4, bool))
            assert len(batch.x.sharding.device_set) == devices
            params, state, opt_state, metrics = step(params, state, opt_state, batch.x, batch.labels,
                                                     jnp.float32(0.1), jax.random.key(1))
            losses.append(float(metrics["loss"]))
        report[devices] = {"losses": losses, "fc": np.asarray(to_host(params)["fc"]["weight"]).tolist(),
                           "mean": np.asarray(to_host(state)["l10"]["tcn1"]["bn"]["running_mean"]).tolist()}
    try:
        make_data_parallel(ParallelConfig()).check_batch_size(5, "data.batch_size")
    except ValueError as error:
        report["odd_batch"] = str(error)
    print(json.dumps(report))
    """
)


@pytest.mark.heavy
def test_two_device_mesh_matches_one_device_trajectory():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "PYTHONPATH": str(REPO),
           "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    one, two = report["1"], report["2"]
    assert len(one["losses"]) == 4 and len(set(one["losses"])) == 4  # the weights really move
    np.testing.assert_allclose(two["losses"], one["losses"], rtol=1e-4)
    np.testing.assert_allclose(two["fc"], one["fc"], rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(two["mean"], one["mean"], rtol=1e-3, atol=1e-5)
    assert "data.batch_size 5 is not divisible by the 2 devices" in report["odd_batch"]


def test_more_devices_than_available_is_an_error():
    assert make_data_parallel(ParallelConfig(devices=1)).num_devices == 1
    with pytest.raises(ValueError, match=r"parallel.devices=64 but only \d+ device"):
        make_data_parallel(ParallelConfig(devices=64))
