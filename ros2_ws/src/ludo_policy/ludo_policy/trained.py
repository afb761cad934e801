"""A trained policy from its run directory: a LUDO learner's ``policy.pt`` or an SB3 run.

Above both the learners and the SB3 baseline (it imports them when called), so that the method
registry (``ludo_policy.methods``), which both of them read, imports neither.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def load_run_policy(run_dir: str | Path, tables: Any) -> tuple[Any, dict[str, Any]]:
    """A trained policy from its run directory (LUDO
    learner or SB3 DQN), checked against the tables."""
    from ludo_policy.learners.agent import POLICY_FILE, LearnedPolicy
    from ludo_policy.sb3_baseline import SB3_FILE, SB3Policy, is_sb3_run

    path = Path(run_dir)
    if is_sb3_run(path):
        return SB3Policy(path, tables), {'policy': str(path)}
    if not (path / POLICY_FILE).is_file() and not path.is_file():
        raise FileNotFoundError(
            f'{path}: no {POLICY_FILE} or {SB3_FILE} (train '
            'with `ludo policy train ... --out RUN/`)'
        )
    policy = LearnedPolicy.load(path)
    policy.check_tables(tables)
    return policy, {'policy': str(path)}
