"""Run a campaign: the specs missing from the store, on an executor, with a live bar.

Each record is written to the store the moment its run finishes, so Ctrl-C, a killed worker or
a lost node loses only the runs in flight; ``resume=True`` skips every spec with a record.

Order: every argument and the output folder are checked (and a Ray cluster joined) before
anything is written; then unreadable records are moved aside (a warning each: they run again),
``campaign.json`` is written and the runs start. The executor is closed on every exit path.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from mjformation.campaign.executors import check_executor_args, make_executor
from mjformation.campaign.files import check_out_folder, make_dir, write_campaign_json, write_text
from mjformation.campaign.spec import RunSpec
from mjformation.campaign.store import ResultStore
from mjformation.core.errors import ScenarioError
from mjformation.outputs.guard import exit_code, signal_name


@dataclass
class CampaignResult:
    """records: one per spec that has a record (in spec order); ran: how many ran now;
    skipped: already in the store; lost: runs whose worker died (no record, re-run on resume);
    interrupted: stopped by Ctrl-C (or SIGTERM / SIGHUP inside ``signals_as_interrupts``: then
    ``interrupt`` names the signal, ``interrupt_code`` is 128 + its number); quarantined:
    unreadable records moved aside (re-run)."""

    root: Path
    specs: list[RunSpec]
    records: list[dict[str, Any]]
    ran: int = 0
    skipped: int = 0
    lost: list[str] = field(default_factory=list)
    interrupted: bool = False
    interrupt: str = ""
    interrupt_code: int = 130
    quarantined: list[str] = field(default_factory=list)

    @property
    def failures(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("status") != "ok"]


def run_campaign(specs: Sequence[RunSpec], root: str | Path, executor: str = "local",
                 workers: int | None = None, address: str | None = None, resume: bool = False,
                 campaign_seed: int = 0, progress: bool = True, rerun_failed: bool = True,
                 ) -> CampaignResult:
    """Run ``specs`` into the store at ``root`` and return every record.

    Without ``resume`` the store must hold no record of these specs (a fresh campaign folder),
    so that a result never silently mixes two campaigns; with it, finished runs are kept.
    """
    root = Path(root)
    check_executor_args(executor, workers, address)
    specs = [s.with_seed(campaign_seed) for s in specs]
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ScenarioError("two runs of the campaign are identical", str(root), "run key", dup)
    check_out_folder(root)
    store = ResultStore(root)
    present = [k for k in keys if store.present(k)]
    if present and not resume:
        raise ScenarioError(f"the folder already holds {len(present)} of these runs; use "
                            "--resume to keep them, or another --out folder", str(root), "--out")
    loaded = {k: store.load(k) for k in present}
    corrupt = [k for k, rec in loaded.items() if rec is None]
    done = {k for k, rec in loaded.items()
            if rec is not None and (not rerun_failed or rec.get("status") == "ok")}
    todo = [s for s in specs if s.key not in done]
    result = CampaignResult(root, specs, [], skipped=len(done))
    # a Ray cluster is joined (and its address errors raised) before anything is written
    ex = make_executor(executor, str(root / "runs"), workers, address) if todo else None
    bar = None
    failed = 0
    t0 = time.perf_counter()
    try:
        make_dir(root)
        store.prepare()
        for k in corrupt:
            moved = store.quarantine(k)
            result.quarantined.append(k)
            print(f"mjformation: warning: {store.path(k)} is not a readable record (truncated "
                  f"or edited); moved to {moved.name}, the run runs again", file=sys.stderr)
        write_campaign_json(root, {"seed": campaign_seed, "executor": executor,
                                   "specs": [s.to_dict() for s in specs]})
        if progress and todo:
            bar = tqdm(total=len(todo), desc=f"campaign ({executor})", unit="run",
                       dynamic_ncols=True)
        if ex is not None:
            for spec_dict, record in ex.imap([s.to_dict() for s in todo]):
                if record is None:
                    result.lost.append(RunSpec.from_dict(spec_dict).key)
                else:
                    store.put(record)
                    result.ran += 1
                    failed += record.get("status") != "ok"
                if bar is not None:
                    bar.set_postfix(done=result.ran, failed=failed, lost=len(result.lost),
                                    running=ex.running, refresh=False)
                    bar.update(1)
    except KeyboardInterrupt as exc:
        result.interrupted = True
        result.interrupt, result.interrupt_code = signal_name(exc), exit_code(exc)
    finally:
        if bar is not None:
            bar.close()
        if ex is not None:
            ex.close()
    result.records = [rec for rec in (store.load(k) for k in keys) if rec is not None]
    write_text(root / "summary.json", json.dumps({
        "runs": len(specs), "recorded": len(result.records), "ran_now": result.ran,
        "skipped": result.skipped, "failed": [r["key"] for r in result.failures],
        "lost": result.lost, "interrupted": result.interrupted, "signal": result.interrupt,
        "quarantined": result.quarantined,
        "wall_time_s": time.perf_counter() - t0}, indent=1))
    return result
