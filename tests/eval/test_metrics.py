"""Bench2Drive metrics on hand-built route records, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maple.eval.metrics import (
    COMFORT_BOUNDS,
    COMFORT_SEGMENT,
    INFRACTION_MULTIPLIERS,
    NUM_CHECKPOINTS,
    InfractionEvent,
    InfractionKind,
    RouteRecord,
    ability_success,
    checkpoint_speeds,
    collision_kind,
    comfort,
    comfort_segments,
    comfort_signals,
    driving_score,
    efficiency,
    infraction_penalty,
    is_comfortable,
    l2_per_waypoint,
    markdown_table,
    mean_ability_success,
    open_loop_l2,
    route_completion,
    success,
    summarize,
)
from maple.scene.types import DT, Ability, AgentType

K = InfractionKind


def trace(speed: np.ndarray, yaw_rate: float = 0.0, yaw0: float = 0.0) -> np.ndarray:
    """A (T, 5) ego trace from a speed profile and a constant yaw rate (yaw wrapped)."""
    speed = np.asarray(speed, dtype=np.float64)
    t = np.arange(len(speed)) * DT
    yaw = yaw0 + yaw_rate * t
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(yaw[:-1]) * DT)])
    y = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(yaw[:-1]) * DT)])
    accel = np.gradient(speed, DT)
    wrapped = np.arctan2(np.sin(yaw), np.cos(yaw))
    return np.stack([x, y, wrapped, speed, accel], axis=-1)


def record(*events: InfractionKind, **kw) -> RouteRecord:
    base = dict(route_id="r0", scenario="HardBreakRoute", abilities=(Ability.EMERGENCY_BRAKE,),
                route_length=100.0, distance_completed=100.0, termination="completed",
                infractions=tuple(InfractionEvent(k, t=float(i)) for i, k in enumerate(events)),
                ego_states=trace(np.full(100, 5.0)))
    base.update(kw)
    return RouteRecord(**base).validate()


# --- driving score -----------------------------------------------------------------------------


def test_clean_completed_route_scores_100_and_succeeds():
    r = record()
    assert route_completion(r) == 100.0
    assert infraction_penalty(r) == 1.0
    assert driving_score(r) == 100.0
    assert success(r)


def test_vehicle_collision_on_completed_route_gives_60():
    r = record(K.COLLISION_VEHICLE)
    assert driving_score(r) == pytest.approx(60.0)
    assert not success(r)


def test_red_light_gives_70():
    assert driving_score(record(K.RED_LIGHT)) == pytest.approx(70.0)


@pytest.mark.parametrize("kind, ds", [
    (K.COLLISION_PEDESTRIAN, 50.0), (K.COLLISION_STATIC, 65.0), (K.STOP_SIGN, 80.0),
    (K.SCENARIO_TIMEOUT, 70.0), (K.YIELD_EMERGENCY, 70.0),
])
def test_each_multiplier(kind, ds):
    assert driving_score(record(kind)) == pytest.approx(ds)


def test_every_kind_has_a_multiplier():
    assert set(INFRACTION_MULTIPLIERS) == set(InfractionKind)


def test_two_events_multiply():
    r = record(K.COLLISION_VEHICLE, K.RED_LIGHT)
    assert infraction_penalty(r) == pytest.approx(0.6 * 0.7)
    assert driving_score(r) == pytest.approx(42.0)
    # the same kind twice multiplies twice
    assert driving_score(record(K.COLLISION_VEHICLE, K.COLLISION_VEHICLE)) == pytest.approx(36.0)


@pytest.mark.parametrize("termination", ["blocked", "route_deviation", "timeout"])
def test_half_completed_route_keeps_its_completion(termination):
    r = record(distance_completed=50.0, termination=termination)
    assert route_completion(r) == pytest.approx(50.0)
    assert driving_score(r) == pytest.approx(50.0)
    assert not success(r)
    assert driving_score(record(K.RED_LIGHT, distance_completed=50.0,
                                termination=termination)) == pytest.approx(35.0)


def test_failed_simulation_counts_zero():
    r = record(distance_completed=80.0, termination="sim_failure")
    assert route_completion(r) == 0.0 and driving_score(r) == 0.0 and not success(r)


def test_off_route_share_multiplies_once():
    r = record(off_route_share=0.25)
    assert infraction_penalty(r) == pytest.approx(0.75)
    assert driving_score(r) == pytest.approx(75.0)
    assert not success(r)
    assert driving_score(record(K.COLLISION_VEHICLE, off_route_share=0.25)) == pytest.approx(45.0)


def test_collision_kind_follows_carla_classes():
    assert collision_kind(AgentType.PEDESTRIAN) is K.COLLISION_PEDESTRIAN
    assert collision_kind(AgentType.CYCLIST) is K.COLLISION_VEHICLE
    assert collision_kind(AgentType.CAR) is K.COLLISION_VEHICLE
    assert collision_kind(AgentType.TRUCK) is K.COLLISION_VEHICLE
    assert collision_kind(AgentType.STATIC) is K.COLLISION_STATIC


def test_validate_rejects_bad_records():
    with pytest.raises(ValueError, match="termination"):
        record(termination="collision")
    with pytest.raises(ValueError, match="checkpoint_ego_speed"):
        record(checkpoint_ego_speed=np.zeros(5))
    with pytest.raises(ValueError, match="ego_states"):
        record(ego_states=np.zeros((10, 4)))
    with pytest.raises(ValueError, match="distance_completed"):
        record(distance_completed=120.0)
    with pytest.raises(ValueError, match="off_route_share"):
        record(off_route_share=1.5)


def test_abilities_accept_strings_and_a_single_group():
    assert record(abilities="merging").abilities == (Ability.MERGING,)
    assert record(abilities=["give_way", Ability.TRAFFIC_SIGNS]).abilities == (
        Ability.GIVE_WAY, Ability.TRAFFIC_SIGNS)


# --- efficiency --------------------------------------------------------------------------------


def test_efficiency_half_the_traffic_speed_is_50():
    r = record(checkpoint_ego_speed=np.full(NUM_CHECKPOINTS, 5.0),
               checkpoint_traffic_speed=np.full(NUM_CHECKPOINTS, 10.0))
    assert efficiency(r) == pytest.approx(50.0)


def test_efficiency_drops_ratios_above_1000_and_missing_traffic():
    ego = np.full(NUM_CHECKPOINTS, 5.0)
    ego[1] = 10.0  # 100 %
    traffic = np.full(NUM_CHECKPOINTS, 10.0)
    traffic[2] = 0.001  # 500000 %: dropped
    traffic[3] = 0.0  # inf: dropped
    traffic[4:8] = np.nan  # no vehicle around: dropped
    ego[8] = np.nan  # never reached: dropped
    r = record(checkpoint_ego_speed=ego, checkpoint_traffic_speed=traffic)
    # kept: checkpoint 0 (50), 1 (100), 9..19 (50 each) -> (12 * 50 + 100) / 13
    assert efficiency(r) == pytest.approx((12 * 50.0 + 100.0) / 13)


def test_efficiency_is_nan_without_traffic():
    assert math.isnan(efficiency(record()))


def test_checkpoint_speeds_average_each_stretch():
    progress = np.arange(200) * 0.5  # 0 .. 99.5 m of a 100 m route, 5 m/s at 10 Hz
    ego = np.full(200, 5.0)
    traffic = np.full(200, 10.0)
    traffic[:10] = np.nan  # stretch 0 (0..5 m): no vehicle around
    traffic[10:15] = 20.0  # stretch 1 (5..10 m): half its steps at 20, half at 10 -> 15
    ego_k, traffic_k = checkpoint_speeds(progress, ego, traffic, route_length=100.0)
    assert ego_k.shape == traffic_k.shape == (NUM_CHECKPOINTS,)
    np.testing.assert_allclose(ego_k, 5.0)
    assert math.isnan(traffic_k[0])
    assert traffic_k[1] == pytest.approx(15.0)
    np.testing.assert_allclose(traffic_k[2:], 10.0)
    # a route ended at 30 m: stretches 6.. never reached
    ego_k, _ = checkpoint_speeds(progress[:60], ego[:60], traffic[:60], route_length=100.0)
    assert np.isfinite(ego_k[:6]).all() and np.isnan(ego_k[6:]).all()


# --- comfort -----------------------------------------------------------------------------------


def hard_brake_speed() -> np.ndarray:
    """100 samples at 10 m/s, braking at -8 m/s^2 for 1 s inside samples 45..55 (segment 2)."""
    s = np.arange(100)
    return np.clip(10.0 - 8.0 * DT * (s - 45), 2.0, 10.0)


def test_constant_speed_straight_is_fully_comfortable():
    assert comfort(record(ego_states=trace(np.full(100, 10.0)))) == 100.0


def test_hard_brake_fails_exactly_its_segment():
    states = trace(hard_brake_speed())
    assert comfort(record(ego_states=states)) == pytest.approx(80.0)  # 4 of 5 segments
    signals = comfort_signals(states[40:60])
    assert signals["lon_accel"].min() == pytest.approx(-8.0, abs=0.1)
    assert not is_comfortable(states[40:60])
    assert all(is_comfortable(states[i:i + 20]) for i in (0, 20, 60, 80))


def test_comfort_signals_of_a_steady_turn():
    # 5 m/s at 0.5 rad/s, crossing the yaw wrap at pi: lateral accel 2.5 m/s^2, comfortable
    states = trace(np.full(20, 5.0), yaw_rate=0.5, yaw0=3.0)
    signals = comfort_signals(states)
    np.testing.assert_allclose(signals["yaw_rate"], 0.5, atol=1e-6)
    np.testing.assert_allclose(signals["lat_accel"], 2.5, atol=0.05)  # savgol edge error
    np.testing.assert_allclose(signals["lon_accel"], 0.0, atol=1e-2)
    np.testing.assert_allclose(signals["yaw_accel"], 0.0, atol=1e-6)
    assert is_comfortable(states)
    assert not is_comfortable(trace(np.full(20, 2.0), yaw_rate=1.2))  # yaw rate > 0.95


def test_comfort_segments_drop_a_short_remainder():
    assert comfort_segments(110) == [slice(i, i + COMFORT_SEGMENT) for i in range(0, 100, 20)]
    assert comfort_segments(15) == [slice(0, 15)]
    assert comfort_segments(0) == []
    # a speed change inside the dropped remainder of a 110-sample trace does not count
    speed = np.concatenate([np.full(100, 10.0), np.linspace(10.0, 9.0, 10)])
    assert comfort(record(ego_states=trace(speed))) == 100.0
    assert math.isnan(comfort(record(ego_states=trace(np.full(2, 1.0)))))


# --- multi-ability -----------------------------------------------------------------------------


def test_ability_success_per_group_and_mean():
    routes = [
        record(abilities=(Ability.MERGING,)),
        record(K.COLLISION_VEHICLE, abilities=(Ability.MERGING,)),
        record(abilities=(Ability.OVERTAKING,)),
        record(K.RED_LIGHT, abilities=(Ability.EMERGENCY_BRAKE, Ability.TRAFFIC_SIGNS)),
        record(abilities=(Ability.GIVE_WAY,)),
        record(abilities=(Ability.TRAFFIC_SIGNS,)),
        record(abilities=(Ability.NONE,)),  # counted in no group
    ]
    rates = ability_success(routes)
    assert rates == {Ability.MERGING: 50.0, Ability.OVERTAKING: 100.0,
                     Ability.EMERGENCY_BRAKE: 0.0, Ability.GIVE_WAY: 100.0,
                     Ability.TRAFFIC_SIGNS: 50.0}
    assert mean_ability_success(rates) == pytest.approx(60.0)
    # a group without routes is NaN and left out of the mean
    rates = ability_success(routes[:3])
    assert math.isnan(rates[Ability.GIVE_WAY])
    assert mean_ability_success(rates) == pytest.approx(75.0)


# --- open loop ---------------------------------------------------------------------------------


def test_open_loop_l2():
    pred = np.zeros((2, 4, 2))
    gt = np.zeros((2, 4, 2))
    gt[0] = [3.0, 4.0]  # 5 m at every waypoint
    gt[1] = [0.0, 1.0]  # 1 m at every waypoint
    assert open_loop_l2(pred, gt) == pytest.approx(3.0)
    np.testing.assert_allclose(l2_per_waypoint(pred, gt), [3.0, 3.0, 3.0, 3.0])
    valid = np.ones((2, 4), dtype=bool)
    valid[1, 2:] = False
    assert open_loop_l2(pred, gt, valid) == pytest.approx((4 * 5.0 + 2 * 1.0) / 6)
    np.testing.assert_allclose(l2_per_waypoint(pred, gt, valid), [3.0, 3.0, 5.0, 5.0])
    assert math.isnan(open_loop_l2(pred, gt, np.zeros((2, 4), dtype=bool)))
    with pytest.raises(ValueError):
        open_loop_l2(pred, gt[:, :3])


# --- summary and table -------------------------------------------------------------------------


def test_summarize_and_markdown_table():
    speeds = dict(checkpoint_ego_speed=np.full(NUM_CHECKPOINTS, 5.0),
                  checkpoint_traffic_speed=np.full(NUM_CHECKPOINTS, 10.0))
    routes = [
        record(K.COLLISION_VEHICLE, abilities=(Ability.MERGING,), **speeds),  # DS 60
        record(abilities=(Ability.OVERTAKING,), **speeds),  # DS 100, success
        record(abilities=(Ability.GIVE_WAY,), distance_completed=40.0, termination="blocked",
               ego_states=trace(hard_brake_speed())),  # DS 40, comfort 80, no traffic
    ]
    s = summarize(routes, l2=0.5)
    assert s["closed_loop/num_routes"] == 3
    assert s["closed_loop/driving_score"] == pytest.approx(200.0 / 3)
    assert s["closed_loop/route_completion"] == pytest.approx(80.0)
    assert s["closed_loop/success_rate"] == pytest.approx(100.0 / 3)
    assert s["closed_loop/efficiency"] == pytest.approx(50.0)  # route 3 has none
    assert s["closed_loop/comfort"] == pytest.approx(280.0 / 3)
    assert s["ability/merging"] == 0.0 and s["ability/overtaking"] == 100.0
    assert s["ability/give_way"] == 0.0 and math.isnan(s["ability/traffic_signs"])
    assert s["ability/mean"] == pytest.approx(100.0 / 3)  # over the three groups with routes
    assert s["infractions/collision_vehicle"] == 1 and s["infractions/red_light"] == 0
    assert s["termination/completed"] == 2 and s["termination/blocked"] == 1
    assert s["open_loop/l2"] == 0.5

    clean = summarize([record(**speeds)])
    assert math.isnan(clean["open_loop/l2"])
    table = markdown_table({"MAPLE": s, "Expert": clean})
    lines = table.splitlines()
    assert lines[0] == ("| Method | DS | SR (%) | Efficiency | Comfort | Merging | Overtaking "
                        "| Emergency Brake | Give Way | Traffic Signs | Mean | L2 (m) |")
    assert lines[1] == "|---|" + "---:|" * 11
    assert lines[2] == ("| MAPLE | 66.67 | 33.33 | 50.00 | 93.33 | 0.00 | 100.00 | - | 0.00 "
                        "| - | 33.33 | 0.50 |")
    assert lines[3] == ("| Expert | 100.00 | 100.00 | 50.00 | 100.00 | - | - | 100.00 | - "
                        "| - | 100.00 | - |")
    assert len(lines) == 4

    with pytest.raises(ValueError):
        summarize([])


def one_signal_at_a_time(states: np.ndarray) -> dict[str, np.ndarray]:
    """The comfort signals of one (T, 5) trace, every derivative its own filter call (the
    definition that :func:`comfort_signals` batches)."""
    from scipy.signal import savgol_filter

    n = len(states)
    w = min(7, n if n % 2 else n - 1)

    def deriv(y):
        return savgol_filter(y, w, 2, deriv=1, delta=DT, axis=0)

    yaw = np.unwrap(states[:, 2])
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    left = np.stack([-fwd[:, 1], fwd[:, 0]], -1)
    acc = deriv(states[:, 3, None] * fwd)
    lon = (acc * fwd).sum(-1)
    rate = deriv(yaw)
    return {"lon_accel": lon, "lat_accel": (acc * left).sum(-1),
            "jerk": deriv(np.hypot(acc[:, 0], acc[:, 1])), "lon_jerk": deriv(lon),
            "yaw_accel": deriv(rate), "yaw_rate": rate}


@pytest.mark.parametrize("length", [5, 20, 237])
def test_stacked_comfort_equals_each_segment_on_its_own(length):
    rng = np.random.default_rng(length)
    speed = np.clip(8 + np.cumsum(rng.normal(0, 0.03, length)), 0, None)
    if length > 110:  # a hard brake
        speed[100:110] -= np.linspace(0, 5, 10)
        speed[110:] -= 5
    states = trace(speed, yaw_rate=0.3)
    states[:, 2] = np.angle(np.exp(1j * (states[:, 2] + np.cumsum(rng.normal(0, 1e-3, length)))))
    segs = comfort_segments(length)
    stack = np.stack([states[s] for s in segs], 1)
    batched = comfort_signals(stack)
    verdicts = []
    for i, seg in enumerate(segs):
        ref = one_signal_at_a_time(states[seg])
        for name, v in ref.items():
            np.testing.assert_array_equal(batched[name][:, i], v, err_msg=name)
            np.testing.assert_array_equal(comfort_signals(states[seg])[name], v, err_msg=name)
        verdicts.append(all(((ref[k] > lo) & (ref[k] < hi)).all()
                            for k, (lo, hi) in COMFORT_BOUNDS.items()))
        assert is_comfortable(states[seg]) == verdicts[-1]
    assert comfort(record(ego_states=states)) == 100.0 * sum(verdicts) / len(segs)
    if length == 237:
        assert 0 < sum(verdicts) < len(segs)  # some segments pass, some fail
