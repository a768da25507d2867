"""The persistent backend: the MemoryStore's state, written through to SQLite (WAL).

Each command commits before it returns, so whatever the service acknowledged is on
disk; ``SqliteStore.open(path)`` on an existing database resumes the run.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from population_store.protocol import Member, RunConfig
from population_store.ranking import tie_of
from population_store.store import AgentStats, JobState, MemoryStore, record_depot_best

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (k TEXT PRIMARY KEY, v TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
  job_id INTEGER PRIMARY KEY, key TEXT NOT NULL, params TEXT NOT NULL, agent TEXT NOT NULL,
  status TEXT NOT NULL, worker TEXT, lease_until REAL NOT NULL, attempt INTEGER NOT NULL,
  waiters TEXT NOT NULL, priority INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS archive (key TEXT PRIMARY KEY, member TEXT NOT NULL, evaluation TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS population (key TEXT PRIMARY KEY);
CREATE TABLE IF NOT EXISTS agents (agent TEXT PRIMARY KEY, kind TEXT NOT NULL, asked INTEGER NOT NULL,
  improvements INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS history (i INTEGER PRIMARY KEY AUTOINCREMENT, entry TEXT NOT NULL);
"""


# The jobs table's columns, in JobState's order, for reading and writing it by name.
JOB_COLUMNS = (
    "job_id",
    "key",
    "params",
    "agent",
    "status",
    "worker",
    "lease_until",
    "attempt",
    "waiters",
    "priority",
)
SAVE_JOB = (
    f"INSERT OR REPLACE INTO jobs ({', '.join(JOB_COLUMNS)}) VALUES ({', '.join('?' * len(JOB_COLUMNS))})"
)
TABLES = {"meta", "jobs", "archive", "population", "agents", "history", "sqlite_sequence"}


class StoreFileError(OSError):
    """A database path that cannot hold a store: a folder, a file that is not SQLite, another
    program's database (never written into). An OSError with the path as its filename, so the
    CLI says it in one line as it does any file it cannot use."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(0, reason, str(path))


def _has_data(path: str | Path) -> bool:
    """Whether a file is there with something in it (an empty file counts as a new database)."""
    p = Path(path)
    return p.is_file() and p.stat().st_size > 0


def check_store_path(path: str | Path) -> None:
    """Raise StoreFileError unless ``path`` can hold a store: a new file (its folder is made,
    as ``ateams run`` makes its --out), or an SQLite database of this store's tables (an empty
    file counts as new)."""
    p = Path(path)
    if p.is_dir():
        raise StoreFileError(p, "is a folder, not a database file")
    if not _has_data(p):
        return
    try:
        db = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
        try:
            tables = {n for (n,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            db.close()
    except sqlite3.Error as exc:
        raise StoreFileError(p, f"not a store's database ({exc})") from None
    if others := tables - TABLES:
        raise StoreFileError(
            p, f"not a store's database: it holds other tables ({', '.join(sorted(others))})"
        )


class SqliteStore(MemoryStore):
    def __init__(self, path: str | Path, config: RunConfig, now: float | None = None) -> None:
        """Create a new run; a database that already holds one is never overwritten."""
        check_store_path(path)
        existing = self.read_config(path) if _has_data(path) else None
        if existing is not None:
            raise FileExistsError(f"{path} already holds run {existing.run!r}; resume it or use another file")
        super().__init__(config, now)
        self.path = str(path)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")  # durable against a process crash in WAL mode
        self.db.executescript(SCHEMA)  # leaves the tables of a run that never recorded its settings
        self.jobs_have_priority = _has_priority(self.db)
        self.db.execute("BEGIN")
        self._save_config()
        self._save_meta()
        self._commit()

    @classmethod
    def create_or_open(
        cls, path: str | Path, config: RunConfig | None, now: float | None = None
    ) -> SqliteStore:
        """Open an existing run (its recorded config wins), or create one with ``config``."""
        check_store_path(path)
        if _has_data(path):
            existing = cls.read_config(path)
            if existing is not None:
                return cls._load(path, existing, now)
        if config is None:
            raise FileNotFoundError(f"{path}: no run recorded here, and no settings to create one")
        return cls(path, config, now)

    @staticmethod
    def read_config(path: str | Path) -> RunConfig | None:
        """The run's recorded settings; a run recorded before ``patient_kinds`` existed counted
        every evaluation toward convergence, and resumed it goes on doing so."""
        rows = _rows(path, "SELECT v FROM meta WHERE k = 'config'")
        if not rows:
            return None
        recorded = json.loads(rows[0][0])
        recorded.setdefault("patient_kinds", [])
        return RunConfig.model_validate(recorded)

    @staticmethod
    def read_stop_reason(path: str | Path) -> str | None:
        """Why a recorded run stopped (None while it has not)."""
        rows = _rows(path, "SELECT v FROM meta WHERE k = 'state'")
        return json.loads(rows[0][0]).get("stop_reason") if rows else None

    @staticmethod
    def read_evaluated(path: str | Path) -> int:
        """How many evaluations a recorded run has (its archive's size)."""
        rows = _rows(path, "SELECT count(*) FROM archive")
        return int(rows[0][0]) if rows else 0

    @staticmethod
    def read_agent_kinds(path: str | Path) -> set[str]:
        """The kinds of agent a recorded run has had (``baseline`` for the GA baseline's run)."""
        return set(SqliteStore.read_agents(path).values())

    @staticmethod
    def read_agents(path: str | Path) -> dict[str, str]:
        """Each agent a recorded run has had, and its kind."""
        return dict(_rows(path, "SELECT agent, kind FROM agents"))

    @staticmethod
    def read_archive(path: str | Path) -> list[Member]:
        """Every plan a recorded run has evaluated, in the order evaluated (its member: the
        agent whose request made the evaluation, the objective, the targets dropped)."""
        members = [Member.model_validate_json(m) for (m,) in _rows(path, "SELECT member FROM archive")]
        return sorted(members, key=lambda m: m.eval_index)

    @classmethod
    def _load(cls, path: str | Path, config: RunConfig, now: float | None = None) -> SqliteStore:
        self = cls.__new__(cls)
        MemoryStore.__init__(self, config, now)
        self.path = str(path)
        self.db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        # One read transaction for every table: a reader of a live run (``ateams report``) sees
        # one snapshot, not a population key whose result was recorded after it read the archive.
        self.db.execute("BEGIN")
        meta = {k: json.loads(v) for k, v in self.db.execute("SELECT k, v FROM meta")}
        state = meta["state"]
        # The run's clock counts the time a store served it: a run resumed after a day's pause
        # goes on from its recorded elapsed time (its history's times, --max-minutes), not from
        # when it was first created. A run no store has served yet (just created by `ateams run`,
        # its store starting) keeps its creation time: start-up counts.
        if "elapsed_s" in state:  # the clock (``now``, from MemoryStore) less the time served
            self.started_at = self.clock - state["elapsed_s"]
        else:
            self.started_at = state["started_at"]
        self.best_key = state["best_key"]
        self.last_improvement_eval = state["last_improvement_eval"]
        self.seq = state["seq"]
        self.next_job_id = state["next_job_id"]
        self.stop_reason = state["stop_reason"]
        # A run recorded before jobs kept their priority has none (0, as its resume had); the
        # column is added at its first write (``_save_job``), not by a reader such as a report.
        self.jobs_have_priority = _has_priority(self.db)
        columns = JOB_COLUMNS if self.jobs_have_priority else (*JOB_COLUMNS[:-1], "0")
        for row in self.db.execute(f"SELECT {', '.join(columns)} FROM jobs ORDER BY job_id"):
            job = JobState(
                row[0],
                row[1],
                json.loads(row[2]),
                row[3],
                row[4],
                row[5],
                row[6],
                row[7],
                set(json.loads(row[8])),
                row[9],
            )
            self.jobs[job.job_id] = job
            self.queue.add(job)
            if job.status != "done":
                self.job_of_key[job.key] = job.job_id
        for key, member, evaluation in self.db.execute("SELECT key, member, evaluation FROM archive"):
            m, ev = Member.model_validate_json(member), json.loads(evaluation)
            if m.tie_min is None:  # recorded before members kept it: one rule for the whole run
                m = m.model_copy(update={"tie_min": tie_of(ev)})
            self.archive[key], self.evaluations[key] = m, ev
            record_depot_best(self.archive[key], self.depot_best)
        self.population = {k for (k,) in self.db.execute("SELECT key FROM population")}
        self.feasible_members = sum(self.archive[k].feasible for k in self.population)
        for agent, kind, asked, imp in self.db.execute("SELECT agent, kind, asked, improvements FROM agents"):
            self.agents[agent] = AgentStats(kind, asked, imp)
        self.history = [json.loads(e) for (e,) in self.db.execute("SELECT entry FROM history ORDER BY i")]
        for m in sorted(self.archive.values(), key=lambda m: m.eval_index):  # the rounds' count, again
            self.counted += self._counts(m)
            if m.eval_index <= self.last_improvement_eval:
                self.counted_at_improvement = self.counted
        return self

    def close(self) -> None:
        try:
            self.db.execute("ROLLBACK") if self.db.in_transaction else None
        finally:
            self.db.close()

    # -- persistence hooks ---------------------------------------------------------------
    def _save_config(self) -> None:
        self.db.execute("INSERT OR REPLACE INTO meta VALUES ('config', ?)", (self.config.model_dump_json(),))

    def _save_meta(self) -> None:
        state = {
            "started_at": self.started_at,
            "best_key": self.best_key,
            "last_improvement_eval": self.last_improvement_eval,
            "seq": self.seq,
            "next_job_id": self.next_job_id,
            "stop_reason": self.stop_reason,
        }
        if self.clock > self.started_at:  # served: a fresh run's clock runs from its creation
            state["elapsed_s"] = self.elapsed(self.clock)
        self.db.execute("INSERT OR REPLACE INTO meta VALUES ('state', ?)", (json.dumps(state),))

    def _save_job(self, job: JobState) -> None:
        if not self.jobs_have_priority:
            self.db.execute("ALTER TABLE jobs ADD COLUMN priority INTEGER NOT NULL DEFAULT 0")
            self.jobs_have_priority = True
        self.db.execute(
            SAVE_JOB,
            (
                job.job_id,
                job.key,
                json.dumps(job.params),
                job.agent,
                job.status,
                job.worker,
                job.lease_until,
                job.attempt,
                json.dumps(sorted(job.waiters)),
                job.priority,
            ),
        )

    def _save_result(self, member: Member, evaluation: dict) -> None:
        self.db.execute(
            "INSERT OR REPLACE INTO archive VALUES (?, ?, ?)",
            (member.key, member.model_dump_json(), json.dumps(evaluation)),
        )

    def _save_population(self, added: list[str], removed: list[str]) -> None:
        self.db.executemany("INSERT OR IGNORE INTO population VALUES (?)", [(k,) for k in added])
        self.db.executemany("DELETE FROM population WHERE key = ?", [(k,) for k in removed])

    def _save_agent(self, agent: str) -> None:
        a = self.agents[agent]
        self.db.execute(
            "INSERT OR REPLACE INTO agents VALUES (?, ?, ?, ?)", (agent, a.kind, a.asked, a.improvements)
        )

    def _save_history(self, entry: dict) -> None:
        self.db.execute("INSERT INTO history (entry) VALUES (?)", (json.dumps(entry),))

    def _commit(self) -> None:
        self.db.execute("COMMIT")
        self.db.execute("BEGIN")


def _has_priority(db: sqlite3.Connection) -> bool:
    """Whether the jobs table has its priority column (added after the first release)."""
    return "priority" in {c[1] for c in db.execute("PRAGMA table_info(jobs)")}


def _rows(path: str | Path, sql: str) -> list[tuple]:
    """A query's rows from a database file, none from a file that is not one of ours."""
    db = sqlite3.connect(str(path))
    try:
        return db.execute(sql).fetchall()
    except sqlite3.DatabaseError:
        return []
    finally:
        db.close()
