"""Thesis Ch. 6.3: learning indicators, TIM/BAL/RNN task switching and the cross-entropy duration search."""

import math

import numpy as np
import pytest
import torch

from ocrl.learning.curriculum.cem import (
    CEConfig,
    bit_layout,
    cross_entropy_durations,
    decode_durations,
    encode_durations,
)
from ocrl.learning.curriculum.indicators import (
    INDICATOR_NAMES,
    critic_norm_indicator,
    indicator_vector,
    td_error_indicator,
)
from ocrl.learning.curriculum.switching import (
    BalanceSwitch,
    RNNSwitch,
    TaskSwitchGRU,
    TimeSwitch,
    load_task_switch_gru,
    make_switch,
    save_task_switch_gru,
    train_task_switch_gru,
)

torch.set_num_threads(1)

TASKS3 = ("upper", "balance", "walk")
IND = np.array([1.0, 0.1, 0.01])


# ----------------------------------------------------------------------------------------------
# indicators


def _sb3(algo, steps=300, learning_starts=50, seed=0):
    from stable_baselines3 import DDPG, TD3

    cls = {"td3": TD3, "ddpg": DDPG}[algo]
    model = cls(
        "MlpPolicy",
        "Pendulum-v1",
        learning_starts=learning_starts,
        batch_size=64,
        buffer_size=2000,
        policy_kwargs={"net_arch": [16, 16]},
        seed=seed,
        device="cpu",
    )
    model.learn(total_timesteps=steps)
    return model


@pytest.fixture(scope="module", params=["td3", "ddpg"])
def agent(request):
    return _sb3(request.param)


def _linears(seq):
    return [m for m in seq if isinstance(m, torch.nn.Linear)]


def _np_mlp(linears, x, squash=False):
    """Forward of an SB3 MLP (Linear-ReLU-...-Linear [-Tanh]) in NumPy from its weights."""
    h = np.asarray(x, dtype=np.float64)
    for k, lin in enumerate(linears):
        h = h @ lin.weight.detach().double().numpy().T + lin.bias.detach().double().numpy()
        if k < len(linears) - 1:
            h = np.maximum(h, 0.0)
    return np.tanh(h) if squash else h


def test_td_error_matches_a_hand_computation(agent):
    np.random.seed(7)  # noqa: NPY002 - SB3's buffer samples with NumPy's global state
    batch = agent.replay_buffer.sample(64)
    obs, act = batch.observations.numpy(), batch.actions.numpy()
    nxt, rew, done = batch.next_observations.numpy(), batch.rewards.numpy(), batch.dones.numpy()
    next_act = _np_mlp(_linears(agent.actor_target.mu), nxt, squash=True)
    q_next = _np_mlp(_linears(agent.critic_target.q_networks[0]), np.hstack([nxt, next_act]))
    q = _np_mlp(_linears(agent.critic.q_networks[0]), np.hstack([obs, act]))
    expected = np.mean(np.abs(rew + agent.gamma * (1.0 - done) * q_next - q))
    assert expected > 1e-3
    assert td_error_indicator(agent, batch=batch) == pytest.approx(expected, rel=1e-5)
    # Without a batch it samples one with NumPy's global state: same seed, same batch.
    np.random.seed(7)  # noqa: NPY002 - SB3's buffer samples with NumPy's global state
    assert td_error_indicator(agent, n_samples=64) == pytest.approx(expected, rel=1e-5)


def test_td_error_is_zero_for_a_critic_fitting_constant_rewards():
    model = _sb3("td3", steps=120, learning_starts=1000)  # fills the buffer, no gradient step
    c = 0.7
    buf = model.replay_buffer
    buf.rewards[:] = c
    buf.dones[:] = 0.0
    buf.timeouts[:] = 0.0
    q_const = c / (1.0 - model.gamma)  # Q = sum_k gamma^k c
    with torch.no_grad():
        for critic in (model.critic, model.critic_target):
            for net in critic.q_networks:
                last = _linears(net)[-1]
                last.weight.zero_()
                last.bias.fill_(q_const)
    assert td_error_indicator(model, n_samples=128) == pytest.approx(0.0, abs=1e-5)
    buf.dones[:] = 1.0  # terminal transitions: target c, error c - Q
    assert td_error_indicator(model, n_samples=128) == pytest.approx(q_const - c, rel=1e-5)


def test_critic_norm_is_the_weight_decay_term_of_the_first_q_network(agent):
    sd = agent.critic.state_dict()
    keys = [k for k in sd if k.startswith("qf0.") and k.endswith(".weight")]
    assert len(keys) == 3  # 16-16 net: three Linear layers
    expected = 1e-3 * sum(float((sd[k].double() ** 2).sum()) for k in keys)
    assert critic_norm_indicator(agent) == pytest.approx(expected, rel=1e-10)
    assert critic_norm_indicator(agent, weight=0.5) == pytest.approx(500 * expected, rel=1e-10)
    if "qf1.0.weight" in sd:  # TD3: the second Q-network does not count
        both = expected + 1e-3 * sum(float((v.double() ** 2).sum()) for k, v in sd.items() if k.startswith("qf1."))
        assert critic_norm_indicator(agent) < both
    with pytest.raises(ValueError, match="weight must be finite"):
        critic_norm_indicator(agent, weight=-1.0)


def test_indicator_vector_and_its_bad_input(agent):
    np.random.seed(3)  # noqa: NPY002 - SB3's buffer samples with NumPy's global state
    batch = agent.replay_buffer.sample(32)
    vec = indicator_vector(agent, 50, 200, batch=batch)
    assert INDICATOR_NAMES == ("length", "td_error", "critic_norm")
    assert vec.shape == (3,)
    np.testing.assert_allclose(vec, [0.25, td_error_indicator(agent, batch=batch), critic_norm_indicator(agent)])
    with pytest.raises(ValueError, match="episode_length must be in"):
        indicator_vector(agent, 201, 200)
    with pytest.raises(ValueError, match="max_length must be > 0"):
        indicator_vector(agent, 0, 0)
    with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
        td_error_indicator(agent, n_samples=0)
    with pytest.raises(ValueError, match="model lacks"):
        td_error_indicator(object())
    w = _linears(agent.critic.q_networks[0])[0].weight
    saved = w.detach().clone()
    try:
        with torch.no_grad():
            w[0, 0] = float("nan")
        with pytest.raises(ValueError, match="non-finite indicator.*td_error"):
            indicator_vector(agent, 10, 200, batch=batch)
    finally:
        with torch.no_grad():
            w.copy_(saved)


# ----------------------------------------------------------------------------------------------
# TIM and BAL


def test_time_switch_switches_exactly_at_the_given_steps():
    s = make_switch("tim", steps=[3000, 5000])
    assert isinstance(s, TimeSwitch) and s.name == "tim"
    s.reset(TASKS3)
    assert [s.step_limit(i) for i in range(3)] == [3000, 5000, None]
    assert s.on_test_episode(0, 2999, IND, 10.0, False) is None
    assert s.on_test_episode(0, 3000, IND, 10.0, False) == 1
    assert s.on_test_episode(1, 4999, IND, 10.0, False) is None
    assert s.on_test_episode(1, 5000, IND, 0.0, True) == 2
    assert s.on_test_episode(2, 10**9, IND, 10.0, False) is None  # never away from the last task
    skip = TimeSwitch([0, 0])  # zero-length tasks are skipped
    skip.reset(TASKS3)
    assert skip.on_test_episode(0, 0, IND, 1.0, False) == 2
    two = TimeSwitch([])
    two.reset(("walk",))
    assert two.step_limit(0) is None and two.on_test_episode(0, 10**6, IND, 1.0, False) is None


def test_time_switch_bad_input():
    with pytest.raises(ValueError, match="expected 2"):
        TimeSwitch([1000]).reset(TASKS3)
    with pytest.raises(ValueError, match="negative steps"):
        TimeSwitch([1000, -5])
    with pytest.raises(ValueError, match="steps must be integers"):
        TimeSwitch([1000.5, 10])
    with pytest.raises(ValueError, match="tasks must be distinct"):
        TimeSwitch([1]).reset(("walk", "walk"))
    s = TimeSwitch([10, 10])
    with pytest.raises(RuntimeError, match="reset"):
        s.step_limit(0)
    s.reset(TASKS3)
    with pytest.raises(ValueError, match="task_index"):
        s.step_limit(3)
    with pytest.raises(ValueError, match="NaN"):
        s.on_test_episode(0, 5, [1.0, float("nan"), 0.0], 1.0, False)


def test_balance_switch_counts_successful_balancing_test_episodes():
    s = make_switch("bal2")
    assert isinstance(s, BalanceSwitch) and s.name == "bal2" and s.success_seconds == 5.0
    s.reset(TASKS3)
    assert s.step_limit(0) is None
    assert s.on_test_episode(0, 100, IND, 4.99, False) is None  # too short
    assert s.on_test_episode(0, 200, IND, 2.0, True) is None  # fell early
    assert s.on_test_episode(0, 300, IND, 5.0, False) is None  # 1st success
    assert s.on_test_episode(0, 400, IND, 2.0, True) is None  # not consecutive: fine
    assert s.on_test_episode(0, 500, IND, 8.0, True) == 1  # 2nd success: balanced 8 s, then fell
    assert s.on_test_episode(1, 100, IND, 30.0, False) is None  # counter per task
    assert s.on_test_episode(1, 200, IND, 30.0, False) == 2
    assert all(s.on_test_episode(2, 100 * k, IND, 30.0, False) is None for k in range(20))  # last task
    s.reset(TASKS3)
    assert s.successes == [0, 0, 0] and s.on_test_episode(0, 1, IND, 6.0, False) is None
    # Non-balancing tasks are never left; nor is a balancing last task.
    s.reset(("walk", "balance"))
    assert all(s.on_test_episode(i, 1, IND, 30.0, False) is None for i in (0, 1) for _ in range(5))
    for n in (1, 5, 10):
        b = make_switch(f"BAL{n}")
        b.reset(("balance", "walk"))
        out = [b.on_test_episode(0, k, IND, 6.0, False) for k in range(n)]
        assert out == [None] * (n - 1) + [1] and b.name == f"bal{n}"
    assert make_switch("bal", n_successes=3, success_seconds=2.0).name == "bal3"


def test_make_switch_bad_specs():
    with pytest.raises(ValueError, match="unknown switching strategy 'foo'"):
        make_switch("foo")
    with pytest.raises(ValueError, match="'tim' needs steps"):
        make_switch("tim")
    with pytest.raises(ValueError, match="'rnn' needs model"):
        make_switch("rnn")
    with pytest.raises(ValueError, match="conflicts with n_successes"):
        make_switch("bal2", n_successes=3)
    with pytest.raises(ValueError, match="n_successes must be an integer >= 1"):
        make_switch("bal0")
    with pytest.raises(ValueError, match="success_seconds"):
        BalanceSwitch(success_seconds=float("nan"))


# ----------------------------------------------------------------------------------------------
# RNN


def _synthetic_run(rng, T=30):
    """Indicator 1 stays below 0.6 except for two spikes; the task is the number of spikes seen
    at *earlier* steps (capped at 2) - a rule the current input alone cannot tell."""
    x = np.column_stack([rng.uniform(0, 1, T), rng.uniform(0, 0.6, T), rng.normal(0, 1, T)])
    s1 = int(rng.integers(3, 12))
    s2 = s1 + int(rng.integers(3, 12))
    x[[s1, s2], 1] = rng.uniform(0.85, 1.0, 2)
    label = np.zeros(T, dtype=int)
    for t in range(T):
        label[t] = min(int(np.sum(x[:t, 1] > 0.8)), 2)
    return x, label, (s1, s2)


@pytest.fixture(scope="module")
def trained_gru():
    rng = np.random.default_rng(0)
    runs = [_synthetic_run(rng)[:2] for _ in range(80)]
    return train_task_switch_gru(runs, TASKS3, epochs=300, seed=0)


def test_gru_learns_a_rule_that_needs_memory(trained_gru):
    model, info = trained_gru
    assert model.tasks == TASKS3 and model.hidden == 6 and model.keep_prob == 0.7
    assert len(info["val_runs"]) == 24 and len(info["train_runs"]) == 56  # 30 % / 70 % of 80 runs
    assert not set(info["val_runs"]) & set(info["train_runs"])
    assert len(info["train_loss"]) == len(info["val_loss"]) == 300
    assert info["train_loss"][-1] < info["train_loss"][0]
    assert info["final_val_accuracy"] > 0.9
    assert info["final_val_accuracy"] == max(info["val_accuracy"]) or info["final_val_loss"] == min(info["val_loss"])
    # Standardisation buffers = statistics of the training runs.
    rng = np.random.default_rng(0)
    runs = [_synthetic_run(rng)[:2] for _ in range(80)]
    train_x = np.concatenate([runs[i][0] for i in info["train_runs"]])
    np.testing.assert_allclose(model.mean.numpy(), train_x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(model.std.numpy(), train_x.std(0), rtol=1e-5)


def test_rnn_switch_switches_at_the_right_moment(trained_gru):
    model, _ = trained_gru
    s = make_switch("rnn", model=model, tasks=TASKS3)
    rng = np.random.default_rng(12345)
    exact = 0
    for _ in range(10):
        x, _, (s1, s2) = _synthetic_run(rng)
        s.reset(TASKS3)
        cur, events = 0, []
        for t in range(len(x)):
            new = s.on_test_episode(cur, 1000 * t, x[t], 10.0, False)
            if new is not None:
                events.append((t, new))
                cur = new
        exact += events == [(s1 + 1, 1), (s2 + 1, 2)]  # one step after each spike
    assert exact >= 9
    assert len(s.history) == 30 and s.last_probabilities.sum() == pytest.approx(1.0)


def test_rnn_switch_rule_on_a_hand_set_network():
    """J = max p - p_current > 0 switches to argmax p, also to a non-adjacent task; J = 0 stays."""
    model = TaskSwitchGRU(n_indicators=3, n_tasks=3)
    with torch.no_grad():
        model.readout.weight.zero_()
        model.readout.bias.copy_(torch.tensor([0.0, 0.0, 0.0]))
    s = RNNSwitch(model, TASKS3)
    s.reset(TASKS3)
    assert s.on_test_episode(0, 10, IND, 1.0, True) is None and s.last_j == pytest.approx(0.0)
    with torch.no_grad():
        model.readout.bias.copy_(torch.tensor([0.0, -1.0, 1.0]))
    assert s.on_test_episode(0, 20, IND, 1.0, True) == 2  # skips "balance"
    e = np.exp([0.0, -1.0, 1.0])
    assert s.last_j == pytest.approx((e[2] - e[0]) / e.sum(), rel=1e-6)
    assert s.on_test_episode(2, 5, IND, 1.0, True) is None
    with torch.no_grad():
        model.readout.bias.copy_(torch.tensor([2.0, 0.0, 0.0]))
    assert s.on_test_episode(2, 5, IND, 1.0, True) == 0  # the RNN may go back
    with pytest.raises(ValueError, match="indicators must have shape"):
        s.on_test_episode(0, 1, np.ones(4), 1.0, False)
    with pytest.raises(ValueError, match="NaN"):
        s.on_test_episode(0, 1, [np.nan, 0, 0], 1.0, False)
    with pytest.raises(ValueError, match="built for tasks"):
        s.reset(("balance", "walk", "upper"))
    with pytest.raises(ValueError, match="3 task outputs but 2 tasks"):
        RNNSwitch(model, ("balance", "walk"))


def test_gru_save_load_round_trip(trained_gru, tmp_path):
    model, _ = trained_gru
    path = save_task_switch_gru(model, tmp_path / "sub" / "gru.pt")
    loaded, tasks = load_task_switch_gru(path)
    assert tasks == loaded.tasks == TASKS3 and not loaded.training
    seq = torch.from_numpy(np.random.default_rng(1).normal(size=(2, 17, 3)).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(model.eval()(seq), loaded(seq))
    assert torch.equal(model.mean, loaded.mean) and torch.equal(model.std, loaded.std)
    s = make_switch("rnn", model=str(path))  # tasks from the file
    s.reset(TASKS3)
    assert isinstance(s, RNNSwitch) and s.tasks == TASKS3
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="cannot read"):
        load_task_switch_gru(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a saved task-switching GRU"):
        load_task_switch_gru(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        load_task_switch_gru(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="does not know its tasks"):
        save_task_switch_gru(TaskSwitchGRU(), tmp_path / "anon.pt")


def test_gru_training_bad_input():
    x = np.zeros((5, 3))
    good = (x, np.zeros(5, dtype=int))
    with pytest.raises(ValueError, match=r"task indices must be in \[0, 3\)"):
        train_task_switch_gru([good, (x, np.full(5, 3))], TASKS3, epochs=1)
    with pytest.raises(ValueError, match="NaN"):
        train_task_switch_gru([good, (np.full((5, 3), np.nan), np.zeros(5, dtype=int))], TASKS3, epochs=1)
    with pytest.raises(ValueError, match=r"task indices must have shape \(5,\)"):
        train_task_switch_gru([good, (x, np.zeros(4, dtype=int))], TASKS3, epochs=1)
    with pytest.raises(ValueError, match="4 indicators per step"):
        train_task_switch_gru([good, (np.zeros((5, 4)), np.zeros(5, dtype=int))], TASKS3, epochs=1)
    with pytest.raises(ValueError, match="val_fraction"):
        train_task_switch_gru([good, good], TASKS3, val_fraction=1.0)
    with pytest.raises(ValueError, match="needs at least 2 runs"):
        train_task_switch_gru([good], TASKS3)
    with pytest.raises(ValueError, match=r"seq must have shape \(B, T, 3\)"):
        TaskSwitchGRU()(torch.zeros(4, 3))


# ----------------------------------------------------------------------------------------------
# cross-entropy method


def test_duration_encoding_round_trip_and_errors():
    max_steps, q = [5000, 2000, 0], 1000
    assert bit_layout(max_steps, q) == [3, 2, 0]
    assert bit_layout([20000, 40000], 1000) == [5, 6]
    for a in range(6):
        for b in range(3):
            d = [a * q, b * q, 0]
            bits = encode_durations(d, max_steps, q)
            assert bits.shape == (5,)
            assert int("".join(map(str, bits[:3])), 2) == a and int("".join(map(str, bits[3:])), 2) == b
            assert decode_durations(bits, max_steps, q).tolist() == d
    assert decode_durations([1, 1, 1, 1, 1], max_steps, q).tolist() == [5000, 2000, 0]  # clipped to the max
    batch = np.array([[0, 0, 1, 0, 1], [1, 0, 0, 1, 0]])
    assert decode_durations(batch, max_steps, q).tolist() == [[1000, 1000, 0], [4000, 2000, 0]]
    with pytest.raises(ValueError, match="got 2 durations for 3 tasks"):
        encode_durations([0, 0], max_steps, q)
    with pytest.raises(ValueError, match="not a multiple of quantum"):
        encode_durations([1500, 0, 0], max_steps, q)
    with pytest.raises(ValueError, match="outside"):
        encode_durations([6000, 0, 0], max_steps, q)
    with pytest.raises(ValueError, match="max_steps must be >= 0"):
        bit_layout([-1000], q)
    with pytest.raises(ValueError, match="5 entries per vector"):
        decode_durations([0, 1], max_steps, q)
    with pytest.raises(ValueError, match="bits must be 0 or 1"):
        decode_durations([0, 2, 0, 0, 0], max_steps, q)
    with pytest.raises(ValueError, match="elite must be in"):
        CEConfig(elite=0.0)
    with pytest.raises(ValueError, match="quantum must be an integer"):
        CEConfig(quantum=0)


def _noisy_quadratic(seed):
    noise = np.random.default_rng(seed)

    def score(d):
        return -(((d[0] - 5000) / 1000) ** 2) - ((d[1] - 20000) / 1000) ** 2 + noise.normal(0.0, 1.0)

    return score


def test_cross_entropy_finds_the_optimal_durations():
    cfg = CEConfig()  # thesis: 6 iterations x 96 runs, 10 % elite, smoothing 0.8
    assert cfg.n_elite == 10
    res = cross_entropy_durations(_noisy_quadratic(1), [20000, 40000], cfg)
    assert len(res["runs"]) == 6 * 96 and len(res["p"]) == 7
    assert res["p"][0] == [0.5] * 11
    mode = decode_durations((np.array(res["p"][-1]) >= 0.5).astype(int), [20000, 40000], 1000)
    assert mode.tolist() == res["mode_durations"]
    assert abs(mode[0] - 5000) <= 2000 and abs(mode[1] - 20000) <= 2000
    p = np.array(res["p"][-1])
    assert np.all(np.minimum(p, 1 - p) < 0.2)  # concentrated
    last = [r["score"] for r in res["runs"] if r["iteration"] == 5]
    first = [r["score"] for r in res["runs"] if r["iteration"] == 0]
    assert np.mean(last) > np.mean(first)


def test_cross_entropy_update_excludes_unscored_runs():
    noise = np.random.default_rng(0)

    def score(d):  # longer second task is better, but runs above 30000 steps do not reach the target
        return None if d[1] > 30000 else d[1] / 1000 + 1e-3 * noise.normal()

    cfg = CEConfig(iterations=4, seed=3)
    res = cross_entropy_durations(score, [20000, 40000], cfg)
    runs0 = [r for r in res["runs"] if r["iteration"] == 0]
    assert any(r["score"] is None for r in runs0)
    scored = sorted((r for r in runs0 if r["score"] is not None), key=lambda r: -r["score"])
    elite_bits = np.array([r["bits"] for r in scored[:10]])
    expected = 0.8 * elite_bits.mean(0) + 0.2 * np.full(11, 0.5)
    np.testing.assert_allclose(res["p"][1], expected)
    assert res["elite_threshold"][0] == scored[9]["score"]
    assert 26000 <= res["mode_durations"][1] <= 30000
    # Nothing scored: p stays put.
    none = cross_entropy_durations(lambda d: None, [20000, 40000], CEConfig(iterations=2, n_runs=8))
    assert none["p"] == [[0.5] * 11] * 3 and none["elite_threshold"] == [None, None]


def test_cross_entropy_is_reproducible_and_checks_scores():
    cfg = CEConfig(iterations=2, n_runs=16, seed=5)
    a = cross_entropy_durations(_noisy_quadratic(2), [20000, 40000], cfg)
    b = cross_entropy_durations(_noisy_quadratic(2), [20000, 40000], cfg)
    c = cross_entropy_durations(_noisy_quadratic(2), [20000, 40000], CEConfig(iterations=2, n_runs=16, seed=6))
    assert a == b
    assert [r["durations"] for r in a["runs"]] != [r["durations"] for r in c["runs"]]
    with pytest.raises(ValueError, match="expected a finite number or None"):
        cross_entropy_durations(lambda d: math.nan, [20000], cfg)
    with pytest.raises(ValueError, match="config must be a CEConfig"):
        cross_entropy_durations(lambda d: 0.0, [20000], {"iterations": 1})
