"""benchmarks/preemption.py: reading `perf sched timehist --state` and charging the learner
threads' time in the run queue to what ran on their CPU, against hand-worked timelines, and
each role's CPU from /proc; and benchmarks/ray_throughput.py: its verdict on a throughput
target from the ratios' interval, and its refusal of bad arguments before any run."""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from benchmarks.preemption import charge, cpu_by_role, learner_threads, parse_timehist, role
from benchmarks.ray_throughput import main as throughput_main
from benchmarks.ray_throughput import verdict
from harness.processes import command_lines, cpu_seconds, process_tree

# Two CPUs. Learner pid 100: main thread 100 on CPU 0, torch thread 101 on CPU 1.
# CPU 0: 100 runs 0.000-0.010 and is preempted (R) by the raylet's thread 201, which runs
#        0.010-0.012; 100 runs again 0.012-0.020 after 2 ms in the run queue.
# CPU 1: 101 runs 0.000-0.010 and sleeps (S); the idle task 0.010-0.013; 101 wakes at 0.013
#        but the actor 301 runs 0.013-0.014 first (1 ms of wake-up delay); 101 0.014-0.020.
TIMEHIST = """\
           time    cpu  task name                       wait time  sch delay   run time  state
                        [tid/pid]                          (msec)     (msec)     (msec)
--------------- ------  ------------------------------  ---------  ---------  ---------  -----
       0.010000 [0000]  python[100]                          0.000      0.000     10.000      R
       0.010000 [0001]  python[101/100]                      0.000      0.000     10.000      S
       0.012000 [0000]  store.io[201/200]                    5.000      0.000      2.000      S
       0.013000 [0001]  <idle>                               0.000      0.000      3.000      I
       0.014000 [0001]  ray::RolloutAct[301]                 7.000      0.000      1.000      S
       0.020000 [0000]  python[100]                          2.000      0.000      8.000      R
       0.020000 [0001]  python[101/100]                      4.000      1.000      6.000      S
       0.020000 [0001]  python[102/100]                      0.000      0.000      0.000      S
"""


def test_parse_timehist_reads_slices_and_skips_headers():
    slices = parse_timehist(TIMEHIST.splitlines())
    assert len(slices) == 8
    first = slices[0]
    assert (first.cpu, first.comm, first.tid, first.pid, first.state) == (0, "python", 100, 100,
                                                                         "R")
    assert first.start == pytest.approx(0.0) and first.end == pytest.approx(0.010)
    store = slices[2]
    assert (store.comm, store.tid, store.pid) == ("store.io", 201, 200)
    idle = slices[3]
    assert (idle.comm, idle.tid, idle.pid) == ("<idle>", 0, 0)
    assert slices[6].delay == pytest.approx(0.001) and slices[6].wait == pytest.approx(0.004)


def test_learner_threads_are_the_busy_ones_named_like_the_main_thread():
    slices = parse_timehist(TIMEHIST.splitlines())
    assert learner_threads(slices, 100) == {100, 101}  # 102 never ran


def test_charge_preemption_and_wakeup_delay_to_what_ran_on_that_cpu():
    slices = parse_timehist(TIMEHIST.splitlines())
    waiting, charged = charge(slices, {100, 101})
    # 2 ms in the run queue on CPU 0 after the preemption, 1 ms of wake-up delay on CPU 1;
    # the 3 ms that 101 slept are not waiting
    assert waiting == pytest.approx(0.003)
    assert charged == pytest.approx({(200, 201, "store.io"): 0.002,
                                     (301, 301, "ray::RolloutAct"): 0.001})


def test_role_from_the_command_line():
    commands = {300: "ray::RolloutActor", 200: "/x/ray/core/src/ray/raylet/raylet --a=b",
                250: "/x/ray/core/src/ray/gcs/gcs_server --c", 400: "python -u log_monitor.py",
                15: "", 900: "/usr/bin/something"}
    tree = {100, 200, 250, 300, 400}
    assert role(100, 100, commands, tree).startswith("learner's process")
    assert role(300, 100, commands, tree) == "rollout actors"
    assert role(200, 100, commands, tree) == "raylet"
    assert role(250, 100, commands, tree) == "GCS"
    assert role(400, 100, commands, tree).startswith("Ray's Python daemons")
    assert role(15, 100, commands, tree) == "kernel"
    assert role(900, 100, commands, tree) == "other processes on the machine"
    assert role(0, 100, commands, tree).startswith("idle CPU")
    assert role(777, 100, commands, tree).startswith("ended before the read")


def test_throughput_verdict_from_the_interval():
    assert verdict((0.95, 0.92, 0.98), 0.90, 3) == "met"
    assert verdict((0.85, 0.80, 0.89), 0.90, 3) == "not met"
    assert verdict((0.90, 0.85, 0.95), 0.90, 3) == "inconclusive"
    assert verdict((0.99, 0.99, 0.99), 0.90, 1) == "inconclusive (n = 1)"


def test_cpu_by_role_sums_each_roles_cpu_between_two_reads():
    commands = {100: "python -m services.cli train --config c.yaml --backend ray",
                200: "/x/ray/core/src/ray/raylet/raylet --raylet_socket_name=s",
                301: "ray::RolloutActor", 302: "ray::RolloutActor.collect", 9: ""}
    before = {100: 10.0, 200: 1.0, 301: 2.0, 302: 2.0, 9: 0.5}
    after = {100: 11.5, 200: 1.25, 301: 2.25, 302: 2.5, 9: 0.5, 400: 0.125}  # 400: new, gone
    used = cpu_by_role(before, after, 100, commands, {100, 200, 301, 302})
    assert used == pytest.approx({"learner (all its threads)": 1.5, "raylet": 0.25,
                                  "rollout actors": 0.75, "kernel": 0.0,
                                  "ended before the read (perf's own sleep, short-lived tools)":
                                  0.125})


def test_cpu_seconds_counts_this_process_busy_time():
    before = cpu_seconds()[os.getpid()]
    t = time.process_time()
    while time.process_time() - t < 0.3:
        pass
    assert cpu_seconds()[os.getpid()] - before >= 0.25


def test_command_lines_and_process_tree_see_a_child():
    child = subprocess.Popen(["sleep", "30"])
    try:
        assert command_lines()[child.pid] == "sleep 30"
        assert child.pid in process_tree(os.getpid())
    finally:
        child.kill()
        child.wait()


@pytest.mark.parametrize("argv", [["--backends", "sync,inline"], ["--backends", ""],
                                  ["--repeats", "0"]])
def test_ray_throughput_refuses_bad_arguments_before_running(argv, monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["ray_throughput", *argv])
    with pytest.raises(SystemExit) as exc:
        throughput_main()
    assert exc.value.code == 2
    assert argv[0] in capsys.readouterr().err
