"""``ateams launch``: start a team file's processes, supervise them, stop them all together.

A process that exits with 0 is done (the run stopped); one a SIGTERM stopped (143) is left
stopped, the run going on; one that exits with 2 has bad input
(``agents.cli.errors``: it would fail the same way again) and is left, its reason in its log
(a router or store so: everything stops, the launcher exits 2; any other: it exits 2 at the end);
one that crashes, is killed or finds no router or store (75) is started again after a back-off
that doubles up to a cap (and resets once it has run for a minute), unless the team's store
has finished (on a machine without it: any of its processes but the router has, with 0):
the run is over. The launcher leaves when every process is done, RUN_OVER_GRACE_S after the
run is over (a process that never reached the store, an agent started on a run already over,
is stopped), or on Ctrl-C / SIGTERM.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from agents.cli.errors import TERMINATED, USAGE_ERROR
from agents.lifetime import ateams_command
from agents.run import AGENT_KINDS, start_child
from agents.teamfile import TeamFile

HEALTHY_S = 60.0
RUN_OVER_GRACE_S = 15.0  # s: once the run is over (``_run_over``), how long the others get to leave


@dataclass
class Supervised:
    name: str
    args: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    done: bool = False
    code: int | None = None  # the exit code that made it done
    next_start: float = 0.0
    backoff: float = 0.0
    started_at: float = field(default=0.0)


def process_specs(team: TeamFile) -> list[Supervised]:
    """The commands of a team file, router and store first."""
    bus = ["--run", team.run.id]
    if team.bus.config:
        bus += ["--config", str(team.bus.config)]
    else:
        for ep in team.bus.connect:
            bus += ["--connect", ep]
    specs = []
    if team.router:
        args = ["router"]
        args += ["--config", str(team.router.config)] if team.router.config else []
        for ep in team.router.listen if not team.router.config else []:
            args += ["--listen", ep]
        for ep in team.router.connect:
            args += ["--connect", ep]
        specs.append(Supervised("router", args))
    if team.store:
        r = team.run
        args = [
            "store",
            "--db",
            str(team.store.db),
            *bus,
            "--scenario",
            r.scenario,
            "--population-size",
            str(r.population_size),
            "--rounds",
            str(r.rounds),
            "--patient-kinds",
            ",".join(r.patient_kinds) or "none",
            "--seed",
            str(r.seed),
        ]
        for flag, value in (
            ("--max-evals", r.max_evals),
            ("--max-minutes", r.max_minutes),
            ("--time-limit", r.time_limit),
            ("--budget", r.budget),
        ):
            if value is not None:
                args += [flag, str(value)]
        specs.append(Supervised("store", args))
    for kind in AGENT_KINDS:
        for i in range(getattr(team.agents, kind)):
            # Numbered where the store is: another machine's agents of a kind would repeat them
            # (every machine's first would be 0); there each draws numbers of its own.
            numbered = ["--instance", str(i)] if team.store else []
            specs.append(Supervised(f"{kind}{i}", ["agent", kind, *numbered, *bus]))
    for i in range(team.worker_count):
        specs.append(Supervised(f"worker{i}", ["worker", "--evaluator", team.evaluator, *bus]))
    return specs


class Launcher:
    def __init__(self, team: TeamFile, log_dir: Path | None = None, out: TextIO = sys.stdout) -> None:
        self.team, self.log_dir, self.out = team, log_dir, out
        self.specs = process_specs(team)
        self.run_over_grace_s = RUN_OVER_GRACE_S

    def command(self, s: Supervised) -> list[str]:
        """The command line of a supervised process (an ateams subcommand of this Python)."""
        return ateams_command(s.args)

    def _start(self, s: Supervised) -> None:
        s.proc = start_child(self.command(s), self.log_dir / f"{s.name}.log" if self.log_dir else None)
        s.started_at = time.monotonic()
        self._say(f"started {s.name} (pid {s.proc.pid}){f', restart {s.restarts}' if s.restarts else ''}")

    def _say(self, msg: str) -> None:
        print(f"[launch {time.strftime('%H:%M:%S')}] {msg}", file=self.out, flush=True)

    def status(self) -> str:
        rows = [f"{'process':<14} {'pid':>7} {'state':<10} restarts"]
        for s in self.specs:
            state = "done" if s.done else "running" if s.proc and s.proc.poll() is None else "waiting"
            rows.append(f"{s.name:<14} {s.proc.pid if s.proc else '-':>7} {state:<10} {s.restarts}")
        return "\n".join(rows)

    def run(self, poll_s: float = 0.2) -> int:
        signal.signal(signal.SIGTERM, _interrupt)
        signal.signal(signal.SIGINT, _interrupt)  # also when started with SIGINT ignored
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            for s in self.specs:
                self._start(s)
            self._say("running:\n" + self.status())
            sup = self.team.supervise
            over_at: float | None = None  # when the run was over
            while True:
                now = time.monotonic()
                for s in self.specs:
                    if s.done:
                        continue
                    if s.proc is None:  # waiting out its back-off
                        if self._run_over():
                            s.done = True
                            self._say(f"{s.name} not restarted: the run has stopped")
                        elif now >= s.next_start:
                            self._start(s)
                        continue
                    code = s.proc.poll()
                    if code is None:
                        continue
                    if code == 0:
                        s.done, s.code = True, code
                        self._say(f"{s.name} finished")
                        continue
                    if code == TERMINATED:  # a SIGTERM from outside stopped it: on purpose
                        s.done, s.code = True, code
                        self._say(f"{s.name} was stopped by a SIGTERM (exit {code}); not restarted")
                        continue
                    if code == USAGE_ERROR:
                        s.done, s.code = True, code
                        self._say(f"{s.name} exited with {code} (bad input: see its log); not restarted")
                        if s.name in ("router", "store"):  # the machine's team cannot work without it
                            self._say(f"stopping every process: the {s.name} cannot run")
                            return USAGE_ERROR
                        continue
                    if not sup.restart:
                        s.done = True
                        self._say(f"{s.name} exited with {code}; not restarted (supervise.restart = false)")
                        continue
                    if self._run_over():
                        s.done = True
                        self._say(f"{s.name} exited with {code} after the run stopped; not restarted")
                        continue
                    healthy = now - s.started_at >= HEALTHY_S
                    s.backoff = (
                        sup.backoff_s if healthy or not s.backoff else min(s.backoff * 2, sup.max_backoff_s)
                    )
                    s.restarts += 1
                    s.proc, s.next_start = None, now + s.backoff
                    self._say(f"{s.name} exited with {code}; restarting in {s.backoff:g} s")
                others = [s for s in self.specs if s.name != "router"]
                if others and all(s.done for s in others):
                    self._say("every process is done")
                    return self._exit_code()
                if self._run_over():
                    over_at = over_at or now
                    if now - over_at > self.run_over_grace_s:  # one that never reached the store
                        left = ", ".join(s.name for s in others if not s.done)
                        self._say(f"the run is over: stopping what still runs ({left})")
                        return self._exit_code()
                time.sleep(poll_s)
        except KeyboardInterrupt:
            self._say("stopping every process")
            return 0
        finally:
            self.stop()

    def _exit_code(self) -> int:
        """The launcher's own: 2 if any process had bad input, else 0."""
        return USAGE_ERROR if any(s.code == USAGE_ERROR for s in self.specs) else 0

    def _run_over(self) -> bool:
        """Whether this team's store has finished (it exits with 0 once the run has stopped),
        or, on a machine without the store, any of its processes but the router has (a worker or
        agent exits with 0 once it has heard the run stop; a SIGTERM of its own ends it with
        TERMINATED, 143, which is not this): a process that fails after that, a worker whose
        result came too late, is not started again only to find no store and fail again
        (without the second rule, on a worker machine, one was restarted with back-off until
        Ctrl-C)."""
        if any(s.name == "store" for s in self.specs):
            return any(s.name == "store" and s.done and s.code == 0 for s in self.specs)
        return any(s.name != "router" and s.done and s.code == 0 for s in self.specs)

    def stop(self, grace_s: float = 10.0) -> None:
        live = [s.proc for s in self.specs if s.proc is not None and s.proc.poll() is None]
        for p in live:
            p.send_signal(signal.SIGTERM)
        end = time.monotonic() + grace_s
        for p in live:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt
