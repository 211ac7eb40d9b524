"""Deployment: export a population member as a self-contained policy and evaluate it (paper's sim-to-real table)."""

from pbrl_torchrl.deploy.evaluate import DEPLOYMENT_VARIANTS, evaluate_policy, format_table
from pbrl_torchrl.deploy.export import ExportedPolicy, export_member, load_exported, member_module

__all__ = ["DEPLOYMENT_VARIANTS", "ExportedPolicy", "evaluate_policy", "export_member", "format_table", "load_exported", "member_module"]
