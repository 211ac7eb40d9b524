"""Deployment: export a population member as a self-contained policy and evaluate it (paper's sim-to-real table)."""

from pbrl_torchrl.deploy.evaluate import TrialResults, deployment_variant, evaluate_policy, format_table, table_row
from pbrl_torchrl.deploy.export import ExportedPolicy, export_member, load_exported, member_module

__all__ = [
    "deployment_variant",
    "ExportedPolicy",
    "evaluate_policy",
    "export_member",
    "format_table",
    "load_exported",
    "member_module",
    "table_row",
    "TrialResults",
]
