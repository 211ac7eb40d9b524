"""One line per config field for ``pbrl config``, condensed from the fields' comments in
:mod:`pbrl_torchrl.recipes.config` and :mod:`pbrl_torchrl.objectives.settings`.

Keyed by ``Class.field`` and looked up along the class's MRO, so ``sac.horizon`` and a plugin
section that subclasses :class:`~pbrl_torchrl.objectives.settings.OffPolicySettings` read the same
line as ``ddpg.horizon``. A test checks that every field of the built-in sections has one.
"""

from __future__ import annotations

__all__ = ["HELP", "field_help"]

HELP: dict[str, str] = {
    # the run
    "RunConfig.name": "the run's folder name under train.run_dir (a taken name gets -1, -2, ...)",
    "RunConfig.seed": "seed of the weights, the initial hyperparameters and (unless env.seed) the envs",
    "RunConfig.algorithm": "the registered algorithm to train; its section (ppo.*, sac.*, ...) holds its settings",
    "RunConfig.plugins": "modules or .py files imported first, to register algorithms, mutations or envs",
    # env
    "EnvConfig.name": "the task: a registered env, gym:<id> (gymnasium) or dmc:<domain>-<task>",
    "EnvConfig.envs_per_member": "parallel envs each member steps per iteration",
    "EnvConfig.device": "where the envs and networks run",
    "EnvConfig.kwargs": "extra make_env options of the task (not num_envs or seed)",
    "EnvConfig.seed": "seed of the envs; null: the run's seed",
    "EnvConfig.physics": "physics backend of the batched-engine tasks: CPU mujoco.batch or MuJoCo Warp",
    # population
    "PopulationConfig.size": "members trained together (PBT needs at least 2)",
    "PopulationConfig.evolve": "run PBT (exploit and explore); false: independent seeds",
    "PopulationConfig.n_start": "per-member env steps before the first evolution (below 1: a fraction of the budget)",
    "PopulationConfig.n_evo": "per-member env steps between evolutions (below 1: a fraction of the budget)",
    "PopulationConfig.ready_after_episodes": "a replaced member is not replaced or copied before this many episodes (0: off)",
    "PopulationConfig.ready_after_env_steps": "a replaced member is not replaced or copied before this many env steps (0: off)",
    "PopulationConfig.quantile": "fraction of members in the top group (copied) and bottom group (replaced)",
    "PopulationConfig.mutation": "how a child's hyperparameters are explored (none: selection only, nothing explored)",
    "PopulationConfig.final_evolution": "keep an evolution due less than n_evo env steps before the end (off: it is skipped)",
    "PopulationConfig.init_run": "init=from_run: the run folder whose final checkpoint the members continue",
    "PopulationConfig.init_members": "init=from_run: the source member rows to continue (empty: its best, by its end ranking)",
    "SubpopulationsConfig.frequencies": "MF-PBT: one evolution frequency (x n_evo) per sub-population; []: one population",
    "PopulationConfig.clamp": "clamp mutated values to the hyperparameters' bounds",
    "PopulationConfig.perturb_low": "perturb: smallest factor a value is multiplied by",
    "PopulationConfig.perturb_high": "perturb: largest factor a value is multiplied by",
    "PopulationConfig.perturb_discrete": "perturb: multiply by exactly perturb_low or perturb_high",
    "PopulationConfig.dexpbt_prob": "dexpbt: probability that a value is changed",
    "PopulationConfig.dexpbt_mu_min": "dexpbt: smallest factor a changed value is multiplied or divided by",
    "PopulationConfig.dexpbt_mu_max": "dexpbt: largest factor a changed value is multiplied or divided by",
    "PopulationConfig.init": "initial hyperparameters: auto (drawn when evolving), sample (always drawn), default, or from_run",
    "PopulationConfig.hyperparameters": "search-space overrides {name: {low, high, default, scale, mutate}}; a tunable setting given low and high joins it",
    "FitnessConfig.window": "training fitness over the last K episodes, the last W env steps, or since the last evolution",
    "FitnessConfig.last": "K episodes or W env steps of the training fitness window",
    "FitnessConfig.source": "what ranks members: deterministic evaluation episodes, or training episodes",
    "FitnessConfig.episodes": "evaluation episodes per member per evolution (source: evaluation)",
    "FitnessConfig.child_window": "a replaced member's training window: its parent's episodes, or empty",
    # every algorithm
    "AlgorithmSettings.horizon": "env steps per member env per iteration (the rollout length)",
    "AlgorithmSettings.epochs": "optimisation passes per iteration (PPO: over the batch; off-policy: gradient steps)",
    "AlgorithmSettings.hidden": "hidden layer widths of the actor and critic MLPs",
    "AlgorithmSettings.activation": "activation of the hidden layers",
    "AlgorithmSettings.gamma": "discount factor",
    "AlgorithmSettings.max_grad_norm": "per-member gradient-norm clipping; 0: none",
    "AlgorithmSettings.normalize_observations": "normalise observations by running mean and variance, per member",
    "AlgorithmSettings.reward_scale": "factor applied to rewards before the loss",
    "AlgorithmSettings.fused_update": "the fused batched-matmul update where there is one; false: TorchRL's loss",
    # PPO
    "PPOSettings.gae_lambda": "lambda of generalised advantage estimation",
    "PPOSettings.clip_epsilon": "PPO's ratio clipping",
    "PPOSettings.critic_coeff": "weight of the critic loss",
    "PPOSettings.loss_critic_type": "loss of the critic",
    "PPOSettings.minibatch_size": "frames per minibatch, per member (must divide envs_per_member x horizon)",
    "PPOSettings.initial_lr": "starting learning rate of the KL-adaptive schedule",
    "PPOSettings.lr_factor": "the learning rate is divided or multiplied by this when KL is above or below kl_threshold",
    "PPOSettings.min_lr": "lowest learning rate of the adaptive schedule",
    "PPOSettings.max_lr": "highest learning rate of the adaptive schedule",
    "PPOSettings.normalize_advantage": "normalise advantages per minibatch",
    "PPOSettings.action_std": "the Gaussian's std: fixed (the actor_variance hyperparameter) or a learned log-std",
    # SAC and DDPG
    "OffPolicySettings.batch_size": "transitions per member per gradient step",
    "OffPolicySettings.buffer_size": "replay buffer transitions per member",
    "OffPolicySettings.n_step": "steps of the n-step return",
    "OffPolicySettings.tau": "soft update rate of the target networks",
    "OffPolicySettings.warmup_steps": "per-env steps of uniform random actions before updates start",
    "OffPolicySettings.loss_function": "loss of the critic",
    "OffPolicySettings.final_obs_fraction": "side ring for final observations of truncated steps (fraction of buffer_size)",
    "OffPolicySettings.checkpoint_replay": "save the replay buffer in checkpoints (large; docs/offpolicy.md)",
    "OffPolicySettings.metrics_batch": "samples per member for the q-value and entropy diagnostics",
    "SACSettings.initial_alpha": "starting entropy temperature",
    "SACSettings.alpha_lr": "learning rate of the entropy temperature",
    "SACSettings.log_std_min": "lower bound of the actor's log-std",
    "SACSettings.log_std_max": "upper bound of the actor's log-std",
    "DDPGSettings.double_q": "two critics, the min in the target (TD3); false: one critic (DDPG)",
    "DDPGSettings.target_policy_smoothing": "TD3-style noise on the target action (needs double_q)",
    "DDPGSettings.policy_noise": "std of the target policy smoothing noise",
    "DDPGSettings.noise_clip": "clip of the target policy smoothing noise",
    # train
    "TrainConfig.total_env_steps": "the budget: env steps per member (rounded up to whole iterations)",
    "TrainConfig.run_dir": "folder that holds the run folders",
    "TrainConfig.log_flush_every": "iterations buffered per log write",
    "TrainConfig.checkpoint_every": "iterations between checkpoints; 0: only at the end",
    "TrainConfig.keep_checkpoints": "newest checkpoints kept in <run>/checkpoints",
    "TrainConfig.progress": "show a progress bar",
    "TrainConfig.threads": "torch intra-op threads per process; 0: auto (1)",
    "TrainConfig.rollout_view": "log a Rerun view of the best member's rollout at the end (batched-engine tasks)",
    "TrainConfig.view_every": "also log a rollout view every this many iterations; 0: only at the end",
    "TrainConfig.view_steps": "steps per rollout view; 0: one full episode",
    "TrainConfig.logger": "the registered run logger: rerun (.rrd) or csv",
    "TrainConfig.compile": "torch.compile of the update step; auto: where the run is long enough to pay it back",
    # dist
    "DistConfig.nproc": "local ranks launched through torchrun's launcher (1: one process)",
    "DistConfig.backend": "torch.distributed backend; auto: nccl on cuda, else gloo",
    "DistConfig.timeout_s": "seconds a collective may wait before the run fails (a dead or hung rank)",
    "DistConfig.max_restarts": "with dist.nproc: restarts of every rank from the last complete checkpoint",
    # replay
    "ReplayConfig.run": "a PBT run folder whose member's hyperparameter schedule this run follows ('': none)",
    "ReplayConfig.member": "that run's member: best or an index",
    "ReplayConfig.schedule": "the schedule itself, filled from the source's lineage (pbrl replay)",
}


def field_help(cls: type, name: str) -> str:
    """The line of field ``name`` of the config class ``cls`` or of a base class; '' when none has one."""
    for klass in cls.__mro__:
        line = HELP.get(f"{klass.__name__}.{name}")
        if line is not None:
            return line
    return ""
