"""The Ray backends, marked `ray` (run with the `[ray]` extra: `python -m pytest -m ray`, as `.ci/run` does in
a venv of its own):
- the harness's `--backend ray`, on a local Ray of 2 CPUs, gives the local backend's results exactly on the
  `smoke` profile, and a failing task is reported by name;
- `python -m benchmarks.rl --backend rllib` trains multi-agent PPO on the ParallelEnv (shared or per-car
  policies, with predictions in the observations)."""

import json

import numpy as np
import pytest

from benchmarks.rl.cli import main
from benchmarks.run.cli import RunOptions, run_benchmark
from benchmarks.run.executor import TaskError
from benchmarks.run.profiles import PROFILES
from benchmarks.run.ray_backend import run_tasks_on_ray
from benchmarks.run.tasks import train_eval

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def ray_two_cpus():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _comparable(out) -> dict:
    """results.json without what is wall time or describes the run rather than its results."""
    payload = json.loads((out / "results.json").read_text())

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k != "seconds"}
        return value

    skip = {"machine", "duration_s", "started", "command"}
    return strip({k: v for k, v in payload.items() if k not in skip})


def test_the_ray_backend_gives_the_local_results_on_smoke(ray_two_cpus, tmp_path, monkeypatch):
    monkeypatch.setenv("F1RACE_CACHE_DIR", str(tmp_path / "datasets"))
    smoke = PROFILES["smoke"]
    local = run_benchmark(RunOptions(profile=smoke, out=tmp_path / "local", jobs=2, figures=False, progress=False))
    on_ray = run_benchmark(
        RunOptions(profile=smoke, out=tmp_path / "ray", backend="ray", figures=False, progress=False)
    )
    assert local["machine"]["backend"] == "local" and on_ray["machine"]["backend"] == "ray"
    # the Ray run trained everything anew, in its own stage cache
    assert (
        len(list((tmp_path / "ray" / "cache" / "train").glob("*/done.json")))
        == len(list((tmp_path / "local" / "cache" / "train").glob("*/done.json")))
        > 0
    )
    assert _comparable(tmp_path / "ray") == _comparable(tmp_path / "local")


def test_a_failing_ray_task_is_named(ray_two_cpus, tmp_path):
    """A task that raises on a Ray worker stops the run with a TaskError naming the task and the error."""
    with pytest.raises(TaskError, match="task not-a-task failed on Ray: AttributeError"):
        run_tasks_on_ray(train_eval, ["not-a-task"], tmp_path, progress=False)


def test_rllib_trains_multi_agent_ppo_on_the_parallel_env(ray_two_cpus, tmp_path):
    """`python -m benchmarks.rl --backend rllib --profile smoke`: a shared policy over 3 cars, and one policy
    per car with CTRV predictions in the observations; each run reaches its step budget with a curve."""
    shared = main(["--backend", "rllib", "--profile", "smoke", "--arms", "none", "--out", str(tmp_path / "shared")])
    (run,) = shared["runs"]
    assert run["run"]["policies"] == "shared" and run["run"]["n_cars"] == 3
    assert run["curve"][-1]["timesteps"] >= 512 and set(run["curve"][-1]["returns"]) == {"shared"}
    saved = json.loads((tmp_path / "shared" / "rllib-results.json").read_text())
    assert saved["runs"][0]["curve"] == run["curve"]
    assert (tmp_path / "shared" / saved["figure"]).stat().st_size > 0

    per_car = main(
        ["--backend", "rllib", "--profile", "smoke", "--arms", "ctrv", "--policies", "per_car", "--cars", "2",
         "--out", str(tmp_path / "per_car")]
    )  # fmt: skip
    returns = per_car["runs"][0]["curve"][-1]["returns"]
    assert set(returns) == {"policy_car_0", "policy_car_1"}


def test_the_prediction_wrapper_goes_through_rllib_s_pettingzoo_wrapper():
    """RLlib sees the ParallelEnv's observation with the predictions appended, per agent."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from benchmarks.rl.rllib_backend import RLlibRun, make_parallel_env

    plain = ParallelPettingZooEnv(make_parallel_env(RLlibRun(n_cars=2), None))
    predicted = ParallelPettingZooEnv(make_parallel_env(RLlibRun(arm="ctrv", n_cars=2), None))
    observations, _ = predicted.reset(seed=0)
    base, _ = plain.reset(seed=0)
    assert set(observations) == {"car_0", "car_1"}
    extra = predicted.observation_space["car_0"].shape[0] - plain.observation_space["car_0"].shape[0]
    assert extra > 0 and observations["car_0"].shape[0] == base["car_0"].shape[0] + extra
    np.testing.assert_array_equal(observations["car_0"][: base["car_0"].shape[0]], base["car_0"])
