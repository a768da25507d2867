"""Run the fault and bad-input tests several times and tabulate what was lost or duplicated.

Every test asserts zero acknowledged results lost and zero jobs lost or recorded twice (and
fails otherwise), so a pass is a row of zeros; a failure is reported with its test.

    python -m bench.faults --repeat 3      # writes bench/results/faults.md
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

from bench.machine import add_out_argument, report_header, write_report

F, T, P = "tests/test_faults.py::", "tests/test_team.py::", "tests/test_protocol.py::"
TESTS = {
    F + "test_killed_worker_job_is_leased_again": "kill -9 a worker mid-job",
    F + "test_hung_worker_lease_runs_out_and_its_late_result_is_a_duplicate": (
        "SIGSTOP a worker mid-job, its lease runs out, SIGCONT: a stale result"
    ),
    F + "test_store_killed_and_restarted_resumes_everything": (
        "kill -9 the store mid-run, restart on the same database"
    ),
    F + "test_router_restart_everyone_reconnects": "kill -9 the router mid-run, restart it",
    F + "test_a_real_solve_longer_than_its_lease_keeps_the_job": (
        "a 4-8 s OR-Tools solve under a 2.5 s lease, a second worker idle: leased once"
    ),
    F + "test_a_plan_that_kills_its_solver_is_recorded_failed_and_the_worker_lives": (
        "a solve that SIGKILLs its process: solved again, then recorded failed; the worker lives"
    ),
    F + "test_each_agent_killed_the_search_goes_on_and_a_restart_rejoins": (
        "kill -9 each agent kind in a run, start it again"
    ),
    F + "test_ctrl_c_then_resume_continues_the_same_run": "Ctrl-C on ateams run, then --resume",
    F + "test_garbage_on_every_key_agents_and_workers_listen_on": (
        "garbage, wrong version, foreign run on population, control, queued, evaluated/*, stats (100 each)"
    ),
    T + "test_store_rejects_bad_messages_and_keeps_serving": (
        "garbage, wrong version, foreign run, > 1 MiB, 200 random byte strings and maps on each of "
        "submit, jobs, complete, renew, remove, population, results; NaN and out-of-range plans"
    ),
    P + "test_fuzzed_bytes_only_ever_raise_protocol_error": "hypothesis: 300 random byte strings",
    P + "test_fuzzed_maps_only_ever_raise_protocol_error": "hypothesis: 300 random maps",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    add_out_argument(ap, "faults.md")
    args = ap.parse_args(argv)
    passes = dict.fromkeys(TESTS, 0)
    failures: dict[str, list[str]] = {t: [] for t in TESTS}
    for i in range(args.repeat):
        r = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-rA", *TESTS], capture_output=True, text=True
        )
        for line in r.stdout.splitlines():
            m = re.match(r"(PASSED|FAILED) ([^\s\[]+)", line)
            if m and m.group(2) in TESTS:
                if m.group(1) == "PASSED":
                    passes[m.group(2)] += 1
                else:
                    failures[m.group(2)].append(f"run {i + 1}: {line[:200]}")
        print(f"round {i + 1}/{args.repeat}: {sum(passes.values())} passes so far", flush=True)
    lines = [
        *report_header("Faults and bad input", "bench.faults", argv),
        "- each test runs real processes on loopback and asserts that no acknowledged result and no job "
        "was lost and nothing was recorded twice (one archive row and one done job per plan); a test "
        "that passed is a row of zeros",
        "",
        "| fault or bad input | tried | passed | acknowledged results lost | jobs lost | recorded twice |",
        "|---|---|---|---|---|---|",
    ]
    for test, label in TESTS.items():
        ok = passes[test]
        zero = "0" if ok == args.repeat else f"see failures ({args.repeat - ok})"
        lines.append(f"| {label} | {args.repeat} | {ok} | {zero} | {zero} | {zero} |")
    bad = [f for fs in failures.values() for f in fs]
    lines += ["", "Failures: " + ("none" if not bad else ""), *bad]
    lines += ["", "Load figures: `bench/results/scale.md`; overhead: `bench/results/overhead.md`."]
    write_report(args.out, lines)
    return 0 if not bad else 1


if __name__ == "__main__":
    raise SystemExit(main())
