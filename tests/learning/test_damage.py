"""Gearbox fatigue, MTBF and fall counting (thesis Ch. 2.3) against hand-computed values."""

import json
import math

import gymnasium
import numpy as np
import pytest
from gymnasium.spaces import Box

from ocrl.learning.damage import DamageCallback, DamageMonitor, GearboxFatigue, SNCurve, reversal_amplitudes

# Default curve: N(a) = 1000 * (1 / a) ** 10, so N(1) = 1000, N(2) = 1000 / 1024, N(3) = 1000 / 59049.
P2, P3 = 2.0**10, 3.0**10  # 1024, 59049


def run(gb: GearboxFatigue, torques, dt: float) -> list[float | None]:
    """Feed samples; return mtbf_start after each one."""
    out = []
    for tau in torques:
        gb.update(np.atleast_1d(tau), dt)
        out.append(gb.mtbf_start)
    return out


# ----------------------------------------------------------------------------------------- SNCurve


def test_sn_cycles_closed_form_and_cutoff():
    sn = SNCurve(exponent=10.0, tau_ref=2.0, n_ref=100.0, min_amplitude=0.1)
    n = sn.cycles([0.5, 2.0, 4.0, 0.1, 0.0999, 0.0])
    assert n.shape == (6,)
    assert n[0] == pytest.approx(100.0 * 4.0**10)  # 104 857 600
    assert n[1] == pytest.approx(100.0)
    assert n[2] == pytest.approx(100.0 / 1024.0)
    assert n[3] == pytest.approx(100.0 * 20.0**10)  # at the cutoff it still counts
    assert np.isinf(n[4]) and np.isinf(n[5])  # below it: no damage
    assert sn.cycles(np.full((2, 3), 2.0)).shape == (2, 3)
    assert sn.damage([2.0, 0.05], teeth=45).tolist() == pytest.approx([1 / 4500, 0.0])
    d = SNCurve()
    assert d.cycles(3.0) == pytest.approx(1000.0 / P3)
    assert np.isinf(d.cycles(5e-4))  # default cutoff 1e-3 N m


def test_sn_calibrated_reaches_target():
    sn = SNCurve()
    amps = np.array([2.0, 3.0, 1.5, 1e-4])
    new = sn.calibrated(amps, duration_s=10.0, target_mtbf_s=100.0)
    # Rate F_hist/10 s times 100 s = 1  =>  F_hist = 0.1 = sum a^10 / (45 n_ref).
    assert new.n_ref == pytest.approx((P2 + P3 + 1.5**10) / (45 * 0.1))
    assert float(np.sum(1.0 / (45 * new.cycles(amps)))) == pytest.approx(0.1)
    assert (new.exponent, new.tau_ref, new.min_amplitude) == (sn.exponent, sn.tau_ref, sn.min_amplitude)
    assert sn.n_ref == 1.0e3  # the original is unchanged (frozen)

    # Calibrated on the reversals of a run's first 4.4 min, that run reaches F = 1 at 4.4 min.
    rng = np.random.default_rng(0)
    dt = 1 / 30
    tau = rng.normal(0, 1.0, 7920)  # 264 s
    cal = sn.calibrated(reversal_amplitudes(tau), len(tau) * dt, 4.4 * 60)
    gb = GearboxFatigue(1, cal)
    run(gb, tau, dt)
    assert gb.fatigue[0] == pytest.approx(1.0)
    assert gb.summary()["mtbf_min"] == pytest.approx(4.4)
    # teeth matter: a 15-tooth gear needs three times the life per tooth.
    assert sn.calibrated(amps, 10.0, 100.0, teeth=15).n_ref == pytest.approx(3 * new.n_ref)


# ------------------------------------------------------------------------------------ GearboxFatigue


def test_hand_sequence_exact_fatigue():
    # +1, +2 | -1, -3 | +0.5: two re-engagements, amplitudes 2 (the + half-cycle) and 3 (the - one).
    seq = [1.0, 2.0, -1.0, -3.0, 0.5]
    assert reversal_amplitudes(seq).tolist() == [2.0, 3.0]
    gb = GearboxFatigue(1)
    mtbf = run(gb, seq, dt=0.5)
    assert gb.reengagements.tolist() == [2]
    f = (P2 + P3) / 45000  # 1/(45 N(2)) + 1/(45 N(3)) = 60073 / 45000
    assert gb.fatigue[0] == pytest.approx(f)
    assert gb.time == pytest.approx(2.5)
    # F = 1024/45000 < 1 after the first re-engagement; it passes 1 at the second, which happens at
    # the start of sample 4 (t = 4 * 0.5 s).
    assert mtbf == [None, None, None, None, 2.0]
    assert gb.rate() == pytest.approx([f / 2.5])
    s = gb.summary()
    assert s["fatigue"] == {"motor0": pytest.approx(f)}
    assert s["reengagements"] == {"motor0": 2}
    assert s["fatigue_max"] == pytest.approx(f) and s["fatigue_sum"] == pytest.approx(f)
    assert s["time_s"] == pytest.approx(2.5)
    assert s["mtbf_start_min"] == pytest.approx(2.0 / 60)
    assert s["mtbf_min"] == pytest.approx(2.5 / f / 60)
    assert s["sn"] == {"exponent": 10.0, "tau_ref": 1.0, "n_ref": 1000.0, "min_amplitude": 1e-3, "teeth": 45}
    json.dumps(s, allow_nan=False)


@pytest.mark.parametrize(
    "seq, count, amps",
    [
        ([1.0, 0.0, 0.0, 1.0], 0, []),  # zeros keep the sign: no re-engagement
        ([1.0, 0.0, 2.0, 0.0, -1.0], 1, [2.0]),  # +1 0 +2 0 | -1
        ([0.0, 0.0, -1.0, 0.0, 1.5, -0.5], 2, [1.0, 1.5]),  # leading zeros start no half-cycle
        ([0.0, 0.0, 0.0], 0, []),
    ],
)


def test_zeros_are_not_sign_changes(seq, count, amps):
    gb = GearboxFatigue(1)
    run(gb, seq, dt=0.1)
    assert gb.reengagements.tolist() == [count]
    assert reversal_amplitudes(seq).tolist() == amps
    assert gb.fatigue[0] == pytest.approx(sum(a**10 for a in amps) / 45000)


def test_small_reversals_count_but_do_no_damage():
    gb = GearboxFatigue(1)
    run(gb, [5e-4, -5e-4, 5e-4, -2.0], dt=0.1)  # peaks 5e-4, 5e-4, 5e-4 < cutoff 1e-3
    assert gb.reengagements.tolist() == [3]
    assert gb.fatigue.tolist() == [0.0]
    assert gb.summary()["mtbf_min"] is None  # no damage: infinite MTBF


def test_motors_are_independent():
    a = [1.0, 2.0, -1.0, -3.0, 0.5]
    b = [-2.0, 0.0, 2.0, 2.0, 0.0]  # one re-engagement, amplitude 2
    c = [0.3, 0.3, 0.3, 0.3, 0.3]  # none
    gb = GearboxFatigue(3, names=["hip_l", "hip_r", "knee_l"])
    run(gb, np.column_stack([a, b, c]), dt=0.1)
    assert gb.reengagements.tolist() == [2, 1, 0]
    assert gb.fatigue.tolist() == pytest.approx([(P2 + P3) / 45000, P2 / 45000, 0.0])
    s = gb.summary()
    assert list(s["fatigue"]) == ["hip_l", "hip_r", "knee_l"]
    assert s["fatigue_max"] == pytest.approx((P2 + P3) / 45000)
    assert s["fatigue_sum"] == pytest.approx((2 * P2 + P3) / 45000)
    for i, seq in enumerate([a, b, c]):  # the same as each motor alone
        one = GearboxFatigue(1)
        run(one, seq, dt=0.1)
        assert one.fatigue[0] == pytest.approx(gb.fatigue[i])


def test_streaming_matches_offline_amplitudes():
    rng = np.random.default_rng(3)
    tau = rng.normal(0, 1.5, (500, 2))
    tau[rng.random(tau.shape) < 0.2] = 0.0
    gb = GearboxFatigue(2, teeth=30)
    run(gb, tau, dt=0.02)
    sn = SNCurve()
    for j in range(2):
        amps = reversal_amplitudes(tau[:, j])
        assert gb.reengagements[j] == amps.size > 100
        assert gb.fatigue[j] == pytest.approx(np.sum(amps**10) / (30 * sn.n_ref))


@pytest.mark.parametrize("amp, half, dt", [(2.0, 3, 0.01), (1.5, 2, 1 / 30)])
def test_mtbf_start_square_wave(amp, half, dt):
    # +A for `half` samples, -A for `half` samples, ...: a re-engagement at every sample j * half
    # (j >= 1), each doing 1/(45 N(A)); F first reaches 1 at re-engagement ceil(45 N(A)).
    n_a = 1000.0 / amp**10
    need = math.ceil(45 * n_a)
    assert need != 45 * n_a  # not a float tie
    k_cross = need * half
    torque = [amp if (k // half) % 2 == 0 else -amp for k in range(k_cross + 3 * half)]
    gb = GearboxFatigue(1)
    mtbf = run(gb, torque, dt)
    first = next(k for k, m in enumerate(mtbf) if m is not None)
    assert first == k_cross
    assert gb.mtbf_start == pytest.approx(k_cross * dt)
    assert gb.reengagements[0] == need + 2  # two more half-cycles ended after the crossing


def test_reset():
    gb = GearboxFatigue(1)
    run(gb, [1.0, -1.0, 1.0], dt=0.1)
    gb.reset()
    run(gb, [-1.0, 2.0], dt=0.1)  # the old half-cycle is forgotten: one re-engagement of amplitude 1
    assert gb.reengagements.tolist() == [1]
    assert gb.fatigue[0] == pytest.approx(1 / 45000)
    assert gb.time == pytest.approx(0.2)


# ------------------------------------------------------------------------------- wrapper / callback


class PatternEnv(gymnasium.Env):
    """Two motors. Motor 0 is +amp[0] for 2 steps, then -amp[1] for 2 steps, ... by a step counter
    that runs on across resets; motor 1 is a constant 0.5 N m. Episodes last `ep_len` steps; every
    other one (the 1st, 3rd, ...) ends in a fall (terminated, fell=True), the others by a time limit."""

    def __init__(self, amp=(1.0, 2.0), ep_len: int = 4, dt: float | None = 0.05) -> None:
        self.observation_space = Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = Box(-1.0, 1.0, (1,), np.float32)
        if dt is not None:
            self.dt = dt
        self.amp, self.ep_len = amp, ep_len
        self.n = 0
        self.ended = 0
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        k = self.n
        self.n += 1
        self.t += 1
        torque = np.array([self.amp[0] if (k // 2) % 2 == 0 else -self.amp[1], 0.5])
        done = self.t >= self.ep_len
        fell = done and self.ended % 2 == 0
        self.ended += int(done)
        return np.zeros(1, np.float32), 0.0, fell, done and not fell, {"torque": torque, "fell": fell}


def expected_f0(amp) -> float:
    """Motor 0 of PatternEnv over 20 steps: re-engagements at k = 2, 4, ..., 18, i.e. 5 ending a
    +amp[0] half-cycle and 4 ending a -amp[1] one (default S-N curve, 45 teeth)."""
    return (5 * amp[0] ** 10 + 4 * amp[1] ** 10) / 45000


def drive(env, steps: int) -> None:
    env.reset()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()


def test_monitor_counts_and_survives_resets():
    mon = DamageMonitor(PatternEnv(), motor_names=["hip", "knee"])
    assert mon.dt == 0.05
    drive(mon, 8)  # two episodes: one fall
    s = mon.summary()
    assert (s["falls"], s["episodes"], s["steps"]) == (1, 2, 8)
    assert s["reengagements"] == {"hip": 3, "knee": 0}  # k = 2, 4, 6
    mon.reset()
    mon.reset()  # resets neither count nor fatigue
    assert mon.summary()["fatigue"] == s["fatigue"]
    drive(mon, 12)  # three more episodes, two of them falls
    s = mon.summary()
    assert (s["falls"], s["episodes"], s["steps"]) == (3, 5, 20)
    # The re-engagements at k = 4, 8, ... straddle episode boundaries and count.
    assert s["reengagements"] == {"hip": 9, "knee": 0}
    assert s["fatigue"]["hip"] == pytest.approx(expected_f0((1.0, 2.0)))  # 4101 / 45000
    assert s["fatigue"]["knee"] == 0.0
    assert s["time_s"] == pytest.approx(20 * 0.05)
    assert s["mtbf_start_min"] is None
    json.dumps(s, allow_nan=False)


def test_monitor_dt_sources():
    mon = DamageMonitor(PatternEnv(dt=None), dt=0.1)
    assert mon.summary()["fatigue"] == {} and mon.summary()["steps"] == 0
    drive(mon, 4)
    assert mon.summary()["time_s"] == pytest.approx(0.4)
    assert mon.gearbox.n_motors == 2  # taken from the first torque
    with pytest.raises(ValueError, match="no dt"):
        DamageMonitor(PatternEnv(dt=None))
    with pytest.raises(ValueError, match="contradicts"):
        DamageMonitor(PatternEnv(dt=0.05), dt=0.033)
    assert DamageMonitor(PatternEnv(dt=0.05), dt=0.05).dt == 0.05


def test_callback_fake_locals_sums_envs():
    amps = [(1.0, 2.0), (2.0, 3.0)]
    envs = [DamageMonitor(PatternEnv(a)) for a in amps]
    for e in envs:
        e.reset()
    cb = DamageCallback(n_motors=2, dt=0.05)
    for _ in range(20):
        infos, dones = [], []
        for e in envs:
            _, _, term, trunc, info = e.step(e.action_space.sample())
            infos.append(info)
            dones.append(term or trunc)
            if term or trunc:
                e.reset()
        cb.locals = {"infos": infos, "dones": np.array(dones)}
        assert cb._on_step() is True
    s = cb.summary()
    f0 = expected_f0(amps[0]) + expected_f0(amps[1])  # (5 + 4*1024 + 5*1024 + 4*59049) / 45000
    assert s["fatigue"] == {"motor0": pytest.approx(f0), "motor1": 0.0}
    assert s["reengagements"] == {"motor0": 18, "motor1": 0}
    assert (s["falls"], s["episodes"], s["steps"], s["n_envs"]) == (6, 10, 40, 2)
    assert s["time_s"] == pytest.approx(40 * 0.05)
    assert s["mtbf_start_min"] == pytest.approx(4 * 2 * 0.05 / 60)  # summed time before step k = 4
    assert s["mtbf_min"] == pytest.approx(2.0 / f0 / 60)
    each = [e.summary() for e in envs]
    assert s["fatigue_max"] == pytest.approx(sum(x["fatigue_max"] for x in each))
    json.dumps(s, allow_nan=False)


def test_callback_in_sb3_learn_matches_wrapper():
    from stable_baselines3 import A2C
    from stable_baselines3.common.vec_env import DummyVecEnv

    sn = SNCurve(n_ref=0.1)  # F passes 1 at the first amplitude-2 re-engagement (k = 4)
    vec = DummyVecEnv([lambda: DamageMonitor(PatternEnv(), sn=sn)])
    cb = DamageCallback(n_motors=2, dt=0.05, sn=sn)
    A2C("MlpPolicy", vec, n_steps=5, seed=0, device="cpu").learn(total_timesteps=20, callback=cb)
    got, want = cb.summary(), vec.envs[0].summary()
    assert got.pop("n_envs") == 1
    assert _same(got, want)
    assert (want["falls"], want["episodes"], want["steps"]) == (3, 5, 20)
    assert want["fatigue"]["motor0"] == pytest.approx((5 + 4 * P2) / (45 * 0.1))
    assert want["mtbf_start_min"] == pytest.approx(4 * 0.05 / 60)


def _same(a, b) -> bool:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        return all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float):
        assert a == pytest.approx(b)
        return True
    assert a == b
    return True


# --------------------------------------------------------------------------------------- bad input


def test_bad_inputs():
    gb = GearboxFatigue(2)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        gb.update([1.0], 0.1)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        gb.update([[1.0, 2.0]], 0.1)
    with pytest.raises(ValueError, match="finite"):
        gb.update([np.nan, 1.0], 0.1)
    with pytest.raises(ValueError, match="finite"):
        gb.update([np.inf, 1.0], 0.1)
    for dt in (0.0, -0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match="dt"):
            gb.update([1.0, 1.0], dt)
    assert gb.time == 0.0 and gb.reengagements.tolist() == [0, 0]  # rejected samples change nothing
    for teeth in (0, -3, 2.5):
        with pytest.raises(ValueError, match="teeth"):
            GearboxFatigue(1, teeth=teeth)
    with pytest.raises(ValueError, match="n_motors"):
        GearboxFatigue(0)
    with pytest.raises(ValueError, match="names"):
        GearboxFatigue(2, names=["a"])
    with pytest.raises(ValueError, match="names"):
        GearboxFatigue(2, names=["a", "a"])
    with pytest.raises(ValueError, match="sn"):
        GearboxFatigue(1, sn={"n_ref": 1.0})
    with pytest.raises(ValueError, match="exponent"):
        SNCurve(exponent=0.0)
    with pytest.raises(ValueError, match="n_ref"):
        SNCurve(n_ref=-1.0)
    with pytest.raises(ValueError, match="tau_ref"):
        SNCurve(tau_ref=np.nan)
    with pytest.raises(ValueError, match="min_amplitude"):
        SNCurve(min_amplitude=-1e-3)
    with pytest.raises(ValueError, match=">= 0"):
        SNCurve().cycles([1.0, -1.0])
    with pytest.raises(ValueError, match="finite"):
        SNCurve().cycles(np.nan)
    with pytest.raises(ValueError, match="no damage"):
        SNCurve().calibrated([1e-4, 0.0], 10.0, 100.0)
    with pytest.raises(ValueError, match="duration_s"):
        SNCurve().calibrated([1.0], 0.0, 100.0)
    with pytest.raises(ValueError, match="target_mtbf_s"):
        SNCurve().calibrated([1.0], 10.0, -1.0)
    with pytest.raises(ValueError, match="1-D"):
        reversal_amplitudes(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="dt"):
        DamageCallback(n_motors=2, dt=0.0)
    with pytest.raises(ValueError, match="teeth"):
        DamageMonitor(PatternEnv(), teeth=0)
    cb = DamageCallback(n_motors=3, dt=0.05)
    cb.locals = {"infos": [{"torque": np.zeros(2)}], "dones": np.array([False])}
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        cb._on_step()
    cb.locals = {"infos": [{}], "dones": np.array([False])}
    with pytest.raises(KeyError, match="torque"):
        cb._on_step()
    mon = DamageMonitor(PatternEnv(), motor_names=["a", "b", "c"])
    mon.reset()
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        mon.step(np.zeros(1, np.float32))
