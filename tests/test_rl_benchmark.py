"""`python -m benchmarks.rl`: the smoke profile end to end, resume, publish, and the report's statistics."""

import json
import math

import numpy as np
import pytest
from scipy import stats

pytest.importorskip("stable_baselines3")

from benchmarks.rl import report  # noqa: E402
from benchmarks.rl.cli import RLOptions, main, publish, run_rl  # noqa: E402
from benchmarks.rl.train import episode_scores, prediction_errors  # noqa: E402
from benchmarks.run.publish import RL_END, RL_START, find_block, replace_block  # noqa: E402


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    root = tmp_path_factory.mktemp("rl")
    options = RLOptions(profile="smoke", jobs=1, out=str(root / "rl"), harness_out=str(root / "harness"))
    return options, run_rl(options)


def test_the_smoke_profile_trains_and_evaluates_every_arm(smoke):
    options, payload = smoke
    arms = payload["summary"]["arms"]
    assert list(arms) == ["none", "oracle", "ctrv", "learned", "learned+regions"]
    for arm, row in arms.items():
        assert row["steps_per_second"] > 0
        assert 0.0 <= row["scores"]["collision"]["mean"] <= 1.0
        assert (row["ade_all"] is None) == (arm == "none")
    assert arms["oracle"]["ade_all"] < arms["ctrv"]["ade_all"]  # the oracle knows the future
    for run in payload["runs"]:
        assert run["timesteps"] >= 512 and len(run["episodes"]) == 2
    assert payload["predictor"]["name"]


def test_a_finished_run_is_read_back_not_trained_again(smoke):
    options, payload = smoke
    again = run_rl(options)
    assert again["runs"] == payload["runs"]
    assert again["duration_s"] < payload["duration_s"]


def test_publish_writes_the_rl_section_and_a_harness_publish_keeps_it(smoke, tmp_path):
    options, payload = smoke
    (tmp_path / "leaderboard.md").write_text("# Leaderboard\n\nharness tables\n")
    target = publish(options.out, root=tmp_path)
    assert json.loads(target.read_text())["summary"] == json.loads(json.dumps(payload["summary"]))
    board = (tmp_path / "leaderboard.md").read_text()
    assert board.startswith("# Leaderboard\n\nharness tables\n") and RL_START in board and RL_END in board
    figure = tmp_path / "benchmarks/results/figures/rl-smoke/rl_learning_curves.png"
    assert figure.stat().st_size > 1000 and figure.relative_to(tmp_path).as_posix() in board
    publish(options.out, root=tmp_path)  # a second publish replaces the section
    assert (tmp_path / "leaderboard.md").read_text().count(RL_START) == 1
    kept = find_block(board, RL_START, RL_END)
    assert replace_block("# New harness tables\n", RL_START, RL_END, kept, append=True).endswith(kept + "\n")


def test_the_arms_act_tactically_by_default_and_can_steer_themselves():
    from benchmarks.rl.arms import make_env
    from benchmarks.rl.profiles import PROFILES
    from f1race_env.tactical import TacticalActions

    assert all(p.actions == "tactical" for p in PROFILES.values())
    tactical, steering = make_env("ctrv", None, "speedway"), make_env("ctrv", None, "speedway", actions="steer")
    assert isinstance(tactical.env, TacticalActions) and not isinstance(steering.env, TacticalActions)
    for env in (tactical, steering):
        env.reset(seed=0)
        assert env.step(env.action_space.sample())[0].shape == env.observation_space.shape
    with pytest.raises(ValueError, match="unknown actions 'throttle'"):
        make_env("none", None, "speedway", actions="throttle")
    with pytest.raises(ValueError, match="actions must be one of"):
        PROFILES["smoke"].replace(actions="throttle")


def test_a_learned_arms_key_names_the_training_not_the_folder_it_was_saved_in():
    """A run moved or cloned to another folder is found in its cache again; another predictor is not."""
    from benchmarks.rl.assets import Assets
    from benchmarks.rl.profiles import PROFILES
    from benchmarks.rl.train import RLTask

    def key(arm, train_key, root):
        assets = Assets("pcmp", train_key, f"{root}/cache/train/{train_key}/model", f"{root}/regions/r", "test")
        return RLTask(arm, 0, PROFILES["smoke"], "speedway", assets).key()

    assert key("learned", "abc", "/here") == key("learned", "abc", "/elsewhere")
    assert key("learned", "abc", "/here") != key("learned", "abd", "/here")
    assert key("learned+regions", "abc", "/here") != key("learned", "abc", "/here")
    assert key("ctrv", "abc", "/here") == key("ctrv", "abd", "/here")  # the other arms use no learned predictor


def test_the_study_races_with_its_own_reward_and_records_it(smoke):
    """The profile's reward weights and pass reward reach the env the agent trains in, the results record
    them, and the leaderboard quotes them (a contact must not outweigh dozens of passes, issue 10)."""
    from benchmarks.rl.arms import make_env
    from benchmarks.rl.cli import section
    from benchmarks.rl.profiles import PROFILES, RL_OVERTAKE, RL_REWARD
    from benchmarks.rl.train import RLTask, task_env
    from f1race_env.overtake import OvertakeTask
    from f1race_env.rewards import RewardConfig

    assert RL_OVERTAKE.reward == 20.0 and RL_REWARD.collision == 0.5
    assert all(p.reward == RL_REWARD and p.overtake == RL_OVERTAKE for p in PROFILES.values())
    # the env a run trains and is evaluated in has its profile's weights, whatever they are
    profile = PROFILES["smoke"].replace(reward=RewardConfig(collision=3.0), overtake=OvertakeTask(reward=7.0))
    env = task_env(RLTask("none", 0, profile, "speedway", None)).unwrapped
    assert env.core.config.reward.collision == 3.0 and env.overtake.reward == 7.0
    assert make_env("none", None, "speedway").unwrapped.core.config.reward == RL_REWARD  # make_env's default
    _, payload = smoke
    assert payload["profile_config"]["reward"]["collision"] == 0.5
    assert payload["profile_config"]["overtake"]["reward"] == 20.0
    assert "a pass earns 20, a contact costs 0.5 and a corner off the track 10 per 0.01 s" in section(payload, "c.png")
    with pytest.raises(TypeError, match="reward must be a RewardConfig"):
        PROFILES["smoke"].replace(reward={"collision": 1.0})


def test_the_section_says_which_actions_and_how_long(smoke):
    from benchmarks.rl.cli import section
    from benchmarks.run.report import duration_text

    _, payload = smoke
    assert payload["profile_config"]["actions"] == "tactical"
    text = section(payload, "curves.png")
    assert "tactical actions (the agent picks an offset" in text and payload["command"] in text
    # what a forecast can add to the present state, measured on the run's own task and evaluation starts
    information = payload["present_state_information"]
    assert information["n_all"] > 0 and 0 < information["ade_all"] < 1.0
    assert f"lies {information['ade_all']:.3f} m on average" in text
    # a run that read its work back from the cache says so, with the work's own time
    assert duration_text(60.0, 50.0, 2, "PPO runs") == "1.0 min"
    assert duration_text(60.0, 600.0, 2, "PPO runs", digits=0).startswith("1 min for its last invocation")
    assert "the PPO runs' own wall times add up to 10 min over 2 workers" in duration_text(60.0, 600.0, 2, "PPO runs")


def test_the_training_trend_pools_the_first_and_last_fifth_of_every_run():
    curve = [[10, 0.0, 1.0, 0, 0], [20, 0.0, 0.0, 0, 0], [50, 0.0, 1.0, 0, 0], [90, 0.0, 0.0, 0, 0]]
    run = {"timesteps": 100, "curve": curve}
    other = {"timesteps": 100, "curve": [[15, 0.0, 1.0, 0, 0], [85, 0.0, 1.0, 0, 0]]}
    run["arm"], other["arm"] = "none", "oracle"
    trend = report.training_overtakes([run, other])
    assert trend["share"] == 0.2 and trend["first"] == 2 / 3 and trend["last"] == 0.5  # pooled: 1, 0, 1 / 0, 1
    assert trend["arms"] == {"none": {"first": 0.5, "last": 0.0}, "oracle": {"first": 1.0, "last": 1.0}}
    assert "per arm, none 0.50 to 0.00, oracle 1.00 to 1.00." in report._training_trend(trend)
    assert "fell away" in report._training_trend(trend) and report.training_overtakes([]) is None


def test_the_reward_weights_can_be_set_from_the_command_line(tmp_path, capsys):
    """--contact-cost, --pass-reward and --ent-coef reach the trained env's reward and PPO, the recorded config,
    the command and the leaderboard's text."""
    from benchmarks.rl.cli import section

    out = tmp_path / "rl"
    payload = main(["--profile", "smoke", "--arms", "none", "--contact-cost", "2", "--pass-reward", "30",
                    "--chase", "0.5", "--ent-coef", "0.01", "--out", str(out), "--jobs", "1"])  # fmt: skip
    assert payload["profile_config"]["reward"]["collision"] == 2.0
    assert payload["profile_config"]["overtake"]["reward"] == 30.0
    assert payload["profile_config"]["overtake"]["chase"] == 0.5
    assert payload["profile_config"]["ppo"]["ent_coef"] == 0.01
    assert "--contact-cost 2.0 --pass-reward 30.0 --chase 0.5 --ent-coef 0.01" in payload["command"]
    text = section(payload, "c.png")
    assert "environment steps per run (entropy bonus 0.01)" in text
    assert "a shaping term pays 0.5 per metre of lead gained on each opponent within 10 m" in text
    for bad in ("-1", "nan"):
        for flag in ("--contact-cost", "--ent-coef", "--chase"):
            with pytest.raises(SystemExit):
                main(["--profile", "smoke", flag, bad])
            assert f"{flag} must be a finite number >= 0" in capsys.readouterr().err


def test_a_runs_key_records_the_chase_shaping_and_line_changes_only_when_they_are_on():
    """Runs from before the options keep their keys: the shaping's fields enter the key only when chase > 0,
    the line changes only when there are any."""
    from dataclasses import asdict, replace

    from benchmarks.rl.profiles import PROFILES
    from benchmarks.rl.train import RLTask, profile_identity

    profile = PROFILES["smoke"].replace(overtake=replace(PROFILES["smoke"].overtake, chase=0.0))
    before = asdict(profile)
    before.pop("forecast_every")  # the default spacing is not in a key either (the test below)
    for name in ("chase", "chase_reach", "line_changes"):
        before["overtake"].pop(name)
    assert profile_identity(profile) == before
    assert PROFILES["smoke"].overtake.chase == 1.0  # the study shapes by default
    chased = profile.replace(overtake=replace(profile.overtake, chase=0.5))
    assert profile_identity(chased)["overtake"]["chase"] == 0.5
    assert RLTask("none", 0, chased, "speedway", None).key() != RLTask("none", 0, profile, "speedway", None).key()
    changing = profile.replace(overtake=replace(profile.overtake, line_changes=0.5))
    assert profile_identity(changing)["overtake"]["line_changes"] == 0.5
    assert RLTask("none", 0, changing, "speedway", None).key() != RLTask("none", 0, profile, "speedway", None).key()


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        main(["--profile", "huge"])
    with pytest.raises(ValueError, match="unknown arms"):
        run_rl(RLOptions(profile="smoke", arms=("telepathy",)))
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match="tensorboard"):
            run_rl(RLOptions(profile="smoke", tensorboard="tb"))


def test_the_interval_is_the_student_t_interval_of_the_seed_means():
    values = np.array([1.0, 2.0, 4.0])
    c = report.interval(values)
    half = stats.t.ppf(0.975, 2) * np.std(values, ddof=1) / math.sqrt(3)
    assert c["mean"] == pytest.approx(7 / 3) and c["high"] - c["mean"] == pytest.approx(half)
    assert math.isnan(report.interval(np.array([1.0]))["low"])


def _arm(overtakes, collision):
    return {
        "scores": {"overtakes": report.interval(np.array(overtakes)), "collision": report.interval(np.array(collision))}
    }


def test_the_goal_check():
    arms = {"none": _arm([0.0, 0.1, 0.2], [0.2] * 3), "oracle": _arm([1.0, 1.1, 0.9], [0.1] * 3)}
    met = report.goal({**arms, "learned": _arm([0.8, 0.7, 0.9], [0.1] * 3)})
    assert met["met"] and met["gap_closed"] == pytest.approx((0.8 - 0.1) / (1.0 - 0.1))
    assert not report.goal({**arms, "learned": _arm([0.3, 0.5, 0.1], [0.1] * 3)})["met"]  # 20% of the gap
    assert not report.goal({**arms, "learned": _arm([0.8, 0.7, 0.9], [0.5] * 3)})["met"]  # more collisions
    assert report.goal(arms) is None
    stuck = {arm: _arm([0.0, 0.0, 0.0], [0.0] * 3) for arm in ("none", "oracle", "learned")}
    assert "no arm overtook" in report.goal_sentence({"arms": stuck, "goal": report.goal(stuck)})
    assert "Goal met" in report.goal_sentence({"arms": arms, "goal": met})


def test_episode_scores_and_the_prediction_error_diagnostic():
    info = {"contacts": 2, "off_track_decisions": 0, "progress": 30.0, "time": 5.0}
    scores = episode_scores({**info, "overtakes": 1, "places_lost": 0}, 12.0, 300.0)
    assert scores["collision"] and not scores["off_track"] and scores["lap_time_s"] == pytest.approx(50.0)
    # one opponent moving 0.05 m per decision along x; a prediction that is 0.1 m ahead of the truth
    positions = [np.array([[0.0, 0.0], [1.0 + 0.05 * t, 0.0]]) for t in range(20)]
    steps = np.arange(1, 61)
    trajectory = np.zeros((1, 60, 4))
    trajectory[0, :, 0] = 1.0 + 0.01 * steps + 0.1
    trace = [({"cars": np.array([1]), "trajectories": trajectory}, positions[0])] + [(None, p) for p in positions[1:]]
    errors = prediction_errors(trace)
    assert len(errors) == 1 and errors[0][0] == pytest.approx(0.1) and errors[0][1]


def test_the_rllib_options_are_checked(capsys):
    """The rllib backend's options are refused with the sb3 one, and its arms exclude the oracle (whose
    future depends on the agents in the multi-agent env); Ray itself is only needed to train."""
    from benchmarks.rl.rllib_backend import RLlibRun

    for flag in (["--policies", "per_car"], ["--cars", "5"], ["--address", "auto"]):
        with pytest.raises(SystemExit):
            main(flag)
        assert "needs --backend rllib" in capsys.readouterr().err
    with pytest.raises(ValueError, match="for the rllib backend"):
        run_rl(RLOptions(profile="smoke", backend="rllib", arms=("oracle",)))
    with pytest.raises(ValueError, match="arm must be one of"):
        RLlibRun(arm="oracle")
    with pytest.raises(ValueError, match="policies must be one of"):
        RLlibRun(policies="league")


def test_the_scripted_reference_policies_run_and_dodge_away_from_the_car_ahead(capsys):
    from benchmarks.rl import scripted
    from benchmarks.rl.arms import make_env
    from f1race_env.tactical import pace_factor

    env = make_env("none", None, "speedway")
    env.reset(seed=0)
    race = env.unwrapped
    lead = race.lead_over_opponents()  # negative: the opponent is ahead; at the start the nearest is 5-10 m
    nearest = int(np.argmax(np.where((lead < 0) & race.sim.active[1:], lead, -np.inf)))
    offset, pace = scripted.dodge(env)
    d_ahead = race.sim.d[1 + nearest]
    assert abs(offset) == 0.8 and (offset * d_ahead < 0 or (d_ahead == 0 and offset < 0))  # the other side
    assert pace_factor(env.config, pace) == pytest.approx(1.0)
    scripted.main(["--episodes", "1"])
    out = capsys.readouterr().out
    assert all(f"| {name} |" in out for name in scripted.POLICIES)
    assert "what a 0.6 s forecast can add to the base observation" in out


def test_the_present_state_leaves_centimetres_for_a_forecast_and_the_oracle_none():
    """The measurement lines forecasts up with what happened: the oracle's futures land within millimetres (it
    is exact while the ego car holds its command), CV extrapolations of the exact present state within tens of
    centimetres but not millimetres."""
    from benchmarks.rl import scripted
    from f1race_env.predictions import TrueFuture

    oracle = scripted.distance_to_future(TrueFuture(), 1)
    present = scripted.present_state_information(1)
    assert oracle["n_all"] == present["n_all"] > 100
    assert oracle["ade_all"] < 0.005 and 0.01 < present["ade_all"] < 0.3
    with pytest.raises(SystemExit):
        scripted.main(["--episodes", "0"])
    with pytest.raises(SystemExit):
        scripted.main(["--line-changes", "-1"])


def test_line_changes_leave_more_for_a_forecast_and_the_oracle_still_sees_them():
    """On the same two starts, opponents that change lines (fast: 1 a second) lie farther from the
    extrapolation of their present state than opponents that hold their lines, and the oracle stays exact."""
    from dataclasses import replace

    from benchmarks.rl import scripted
    from benchmarks.rl.profiles import RL_OVERTAKE
    from f1race_env.predictions import TrueFuture

    changing = replace(RL_OVERTAKE, line_changes=1.0)
    held, moved = (scripted.present_state_information(2, overtake=task) for task in (RL_OVERTAKE, changing))
    assert moved["ade_all"] > 1.2 * held["ade_all"]
    assert scripted.distance_to_future(TrueFuture(), 2, overtake=changing)["ade_all"] < 0.005


def test_a_study_with_line_changes_is_published_beside_the_one_without(smoke, tmp_path):
    """--line-changes reaches the trained env and the recorded config; its run has a folder and results of its
    own, and the RL section shows both studies, opponents holding their lines first."""
    from benchmarks.rl.cli import study_name

    assert study_name("quick", 0.0) == "rl-quick" and study_name("quick", 0.5) == "rl-quick-line-changes"
    held_options, _ = smoke
    options = RLOptions(
        profile="smoke", arms=("none",), line_changes=0.5, jobs=1, out=str(tmp_path / "lc"), harness_out="unused"
    )
    payload = run_rl(options)
    assert payload["profile_config"]["overtake"]["line_changes"] == 0.5
    assert "--line-changes 0.5" in payload["command"]
    assert "each opponent heads for another race line 0.5 times a second" in (tmp_path / "lc" / "rl.md").read_text()
    (tmp_path / "leaderboard.md").write_text("# Leaderboard\n")
    assert publish(options.out, root=tmp_path).name == "rl-smoke-line-changes.json"
    publish(held_options.out, root=tmp_path)
    board = (tmp_path / "leaderboard.md").read_text()
    held = board.index("### The smoke profile, opponents that hold their lines")
    changing = board.index("### The smoke profile, opponents that change lines (0.5 times a second each")
    assert held < changing and board.count(RL_START) == 1
    assert "benchmarks/results/figures/rl-smoke-line-changes/rl_learning_curves.png" in board


def test_the_placebo_arm_sees_only_an_extrapolation_of_the_present_state():
    """The placebo's 36 inputs are a constant-velocity extrapolation of the opponents' exact present poses
    (x + v t cos(theta), y + v t sin(theta)): nothing the base observation does not hold. It is a control
    that a run trains only when asked (`--arms`)."""
    from benchmarks.rl.arms import make_env
    from benchmarks.rl.profiles import ARMS, DEFAULT_ARMS

    assert "placebo" in ARMS and "placebo" not in DEFAULT_ARMS
    env = make_env("placebo", None, "speedway")
    assert env.observation_space.shape == make_env("ctrv", None, "speedway").observation_space.shape
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([0.0, 0.0], np.float32))
    found = info["predictions"]
    pose = env.unwrapped.sim.poses[found["cars"]]
    t = 0.01 * np.arange(1, 61)[None, :]
    x = pose[:, :1] + pose[:, 3:4] * t * np.cos(pose[:, 2:3])
    y = pose[:, 1:2] + pose[:, 3:4] * t * np.sin(pose[:, 2:3])
    np.testing.assert_allclose(found["trajectories"][..., 0], x, atol=1e-5)
    np.testing.assert_allclose(found["trajectories"][..., 1], y, atol=1e-5)


def test_the_forecast_arms_can_observe_fewer_points():
    """`forecast_every=60` observes each opponent slot's forecast at 0.6 s only: 6 inputs for 3 slots instead of
    36, and they are the last of the six points (same seed, same noise, same forecasts). A run's key records the
    spacing only when it is not the default, and the leaderboard says how forecasts were observed."""
    from benchmarks.rl.arms import make_env
    from benchmarks.rl.cli import forecast_text
    from benchmarks.rl.profiles import PROFILES
    from benchmarks.rl.train import RLTask, profile_identity

    base = make_env("none", None, "speedway").observation_space.shape[0]
    six, one = make_env("ctrv", None, "speedway"), make_env("ctrv", None, "speedway", every=60)
    assert (six.observation_space.shape[0], one.observation_space.shape[0]) == (base + 36, base + 6)
    six.reset(seed=3)
    one.reset(seed=3)
    for _ in range(5):
        obs_six, *_ = six.step(np.array([0.3, 0.2], np.float32))
        obs_one, *_ = one.step(np.array([0.3, 0.2], np.float32))
    np.testing.assert_array_equal(obs_one[:base], obs_six[:base])
    for slot in range(3):
        last = obs_six[base + 12 * slot + 10 : base + 12 * slot + 12]
        np.testing.assert_array_equal(obs_one[base + 2 * slot : base + 2 * slot + 2], last)
    profile = PROFILES["smoke"]
    assert "forecast_every" not in profile_identity(profile)
    sparse = profile.replace(forecast_every=60)
    assert profile_identity(sparse)["forecast_every"] == 60
    assert RLTask("ctrv", 0, sparse, "speedway", None).key() != RLTask("ctrv", 0, profile, "speedway", None).key()
    assert forecast_text({}) == "forecasts observed as 6 points per opponent slot (at 0.1, 0.2, 0.3, 0.4, 0.5, 0.6 s), "
    assert forecast_text({"forecast_every": 60}) == "forecasts observed as one point per opponent slot (at 0.6 s), "
    with pytest.raises(ValueError, match="forecast_every must be at most the horizon"):
        profile.replace(forecast_every=61)
    with pytest.raises(SystemExit):
        main(["--profile", "smoke", "--forecast-every", "0"])
