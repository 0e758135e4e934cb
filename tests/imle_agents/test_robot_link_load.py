"""``imle bench robot-link --load``: the controller keeps streaming while 8 other clients
contend for control, and every request gets its own reply (times: docs/benchmarks.md)."""

from imle_agents.bench.robot_link import load_report, load_test


def test_contending_clients_are_refused_busy_and_the_stream_loses_nothing():
    result = load_test(minutes=0.05, n_contenders=8)
    assert result["lost"] == 0 and result["stale_replies"] == 0
    assert result["stream_refused"] == {}  # nobody took control from the streamer
    assert result["contender_codes"].get("busy", 0) > 0
    assert set(result["contender_codes"]) <= {"busy"}  # refused for that reason only
    assert result["stream_steps_per_s"] > 0
    assert "8 contenders + 1 stream at 200 Hz" in load_report(result)
