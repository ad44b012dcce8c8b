"""ExportPolicy as ONNX, run in the real onnxruntime: for a trained SAC, TD3 (with observation
normalisation, two action dimensions) and PPO job, the model passes the `onnx` checker and
its actions for 1000 random observations equal Act's deterministic ones within 1e-5; for the
discrete DQN and A2C jobs (Q-values and logits ending in ArgMax) they are Act's indices."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import pytest

from dojo_client import Client
from dojo_client.cli import main as cli_main

#: Each job: algorithm, environment, hyperparameters, budget.
JOBS = {
    "sac": ("Pendulum-v1", {"net_arch": [64, 64], "batch_size": 64, "learning_starts": 500}, 1500),
    "td3": (
        "LunarLanderContinuous-v3",
        {"net_arch": [32, 32], "batch_size": 64, "learning_starts": 500, "normalize": True},
        1500,
    ),
    "ppo": ("Pendulum-v1", {"net_arch": [32, 32], "n_steps": 256, "n_envs": 2}, 1024),
    "dqn": ("LunarLander-v3", {"net_arch": [32, 32], "learning_starts": 200}, 1500),
    "a2c": ("Acrobot-v1", {"net_arch": [32, 32]}, 1000),
}

#: How far apart the runtime's actions and Act's may be (environment units).
TOLERANCE = 1e-5


@pytest.mark.parametrize("algo", sorted(JOBS))
def test_onnx_policy_acts_as_the_server_does(client: Client, tmp_path: Path, algo: str) -> None:
    env_id, hyperparams, steps = JOBS[algo]
    job = client.start_job(algo, env_id, steps, seed=3, hyperparams=hyperparams)
    done = client.wait(job.job_id, timeout=120)
    assert done.state == "SUCCEEDED", done

    exported = client.export_onnx(job.job_id, tmp_path / f"{algo}.onnx")
    model = onnx.load(exported.path)
    onnx.checker.check_model(model, full_check=True)
    assert model.opset_import[0].version >= 17
    assert [i.name for i in model.graph.input] == ["observation"]
    assert [o.name for o in model.graph.output] == ["action"]

    space = next(e for e in client.environments() if e.id == env_id).observation_space
    low = np.maximum(np.asarray(space.low, dtype=np.float64), -5.0)
    high = np.minimum(np.asarray(space.high, dtype=np.float64), 5.0)
    rng = np.random.default_rng(0)
    observations = rng.uniform(low, high, size=(1000, len(low))).astype(np.float32)

    session = onnxruntime.InferenceSession(exported.path, providers=["CPUExecutionProvider"])
    (actions,) = session.run(["action"], {"observation": observations})
    action_space = exported.description["action_space"]
    discrete = "n" in action_space
    assert actions.shape == (1000, 1 if discrete else action_space["shape"][0])
    served = [client.act(job.job_id, obs) for obs in observations]
    if discrete:
        # Act gives the index as an int; the model, as a float in a column.
        assert all(isinstance(k, int) and 0 <= k < action_space["n"] for k in served)
        assert len(set(served)) > 1, f"{algo}: one action for every observation"
        served = [[k] for k in served]
    served = np.array(served, dtype=np.float64)
    gap = np.abs(actions.astype(np.float64) - served).max()
    assert gap <= TOLERANCE, f"{algo}: largest difference from Act {gap:.3g}"


def test_cli_exports_onnx_beside_safetensors(
    client: Client, finished_job, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "policy.onnx"
    weights = tmp_path / "policy.safetensors"
    argv = ["--address", client.address, "export", finished_job.job_id, str(weights)]
    assert cli_main(argv + ["--onnx", str(model)]) == 0
    assert capsys.readouterr().out.split() == [
        str(weights),
        str(weights.with_suffix(".json")),
        str(model),
    ]
    onnx.checker.check_model(onnx.load(model))
    assert cli_main(["--address", client.address, "export", finished_job.job_id]) == 2
    assert "give PATH (safetensors), --onnx FILE, or both" in capsys.readouterr().err
