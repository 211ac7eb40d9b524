"""Override lists that several test files train the Pendulum recipe with, kept in one place so the
files that share a run size cannot drift apart."""

# a campaign's runs (test_campaign.py, test_slurm_cluster.py): 100-step iterations, an evolution
# every 0.2 of the run, a checkpoint and a log flush every iteration
CAMPAIGN_TINY = [
    "env.envs_per_member=2",
    "ppo.horizon=100",
    "ppo.minibatch_size=100",
    "ppo.epochs=1",
    "ppo.hidden=[16]",
    "population.n_start=0.2",
    "population.n_evo=0.2",
    "train.checkpoint_every=1",
    "train.log_flush_every=1",
    "train.rollout_view=false",
]

# a short run whose episodes end in every run (an evolution needs a finished one), a checkpoint
# every iteration (test_hardening.py, test_security.py)
SMALL_WITH_EPISODES = [
    "env.envs_per_member=4",
    "ppo.horizon=32",
    "ppo.minibatch_size=64",
    "ppo.hidden=[16,16]",
    "train.progress=false",
    "population.n_start=64",
    "population.n_evo=64",
    "train.checkpoint_every=1",
    "ppo.epochs=1",
    "env.kwargs={max_episode_steps: 50}",
]
