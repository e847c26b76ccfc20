"""The results as a markdown table: attack, attempted, achieved, figures (the measured values,
flattened), detail.
"""

from __future__ import annotations

import json

from tools.adversarial.attacks.base import AttackResult


def figures(measured: dict) -> str:
    def flat(d: dict, prefix: str = "") -> list[str]:
        out = []
        for k, v in d.items():
            if k in ("replies", "seconds", "knowledge"):
                continue
            if isinstance(v, dict) and k != "keys":
                out += flat(v, f"{prefix}{k}.")
            else:
                out.append(f"{prefix}{k}={json.dumps(v, default=str)}")
        return out

    return "; ".join(flat(measured)).replace("|", "\\|")


def results_table_md(results: list[AttackResult]) -> str:
    """A markdown table: attack, attempted, achieved, figures, detail."""
    lines = ["| attack | attempted | achieved | figures | detail |", "|---|---|---|---|---|"]
    for r in results:
        detail = r.detail.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {r.name} | {r.attempted} | {'**yes**' if r.achieved else 'no'} | {figures(r.measured)} | {detail} |")
    return "\n".join(lines)
