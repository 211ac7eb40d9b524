#!/usr/bin/env bash
# A one-node SLURM cluster on this machine (munged + slurmctld + slurmd on localhost), for the
# tests of `pbrl campaign --launcher slurm` (tests/test_slurm_cluster.py) and for trying the
# launcher without a cluster. Idempotent: a cluster that already answers is left as it is.
#   bash scripts/slurm_local.sh            install (Debian: slurm-wlm, munge) if missing, configure, start
#   bash scripts/slurm_local.sh --no-install   fail (exit 3) instead of installing
# Needs root. Exit 0: `sinfo` shows the node idle/mixed; 3: the packages are missing and were not
# installed; 4: the daemons did not come up (see /var/log/slurm/*.log); 5: another caller held the
# lock for 15 minutes.
set -euo pipefail

install=1
[ "${1:-}" = "--no-install" ] && install=0
# one caller at a time (parallel test workers): apt-get and the daemons' start must not race
if command -v flock >/dev/null 2>&1; then
    lock="${TMPDIR:-/tmp}/pbrl_slurm_local.lock"
    exec 9>"$lock"
    flock -w 900 9 || { echo "slurm_local: $lock is still locked after 900 s (fuser -v $lock names the holder)" >&2; exit 5; }
fi

ready() {
    command -v sinfo >/dev/null 2>&1 && timeout 5 sinfo -h -o %T 2>/dev/null | grep -Eq '^(idle|mixed|allocated)'
}
if ready; then
    echo "slurm_local: the cluster is up ($(sinfo -h -o '%N %c CPUs %T'))"
    exit 0
fi

if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
    if [ "$install" = 0 ] || [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
        echo "slurm_local: slurm-wlm/munge are not installed (install: apt-get install -y slurm-wlm munge, as root)" >&2
        exit 3
    fi
    start=$(date +%s)
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/tmp/slurm_local_apt.log 2>&1 || {
        apt-get update -q >>/tmp/slurm_local_apt.log 2>&1 &&
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >>/tmp/slurm_local_apt.log 2>&1
    } || { echo "slurm_local: apt-get install slurm-wlm munge failed (/tmp/slurm_local_apt.log)" >&2; exit 3; }
    echo "slurm_local: installed slurm-wlm and munge in $(( $(date +%s) - start )) s"
fi

node=$(hostname -s)
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge /var/lib/munge /var/log/munge
# munge: a key once, then the daemon (it refuses to run as root without --force)
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
chmod 0700 /etc/munge && chmod 0400 /etc/munge/munge.key
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    # 9>&-: a daemon must not inherit the lock's descriptor, or it holds the lock for as long as
    # it runs and every later call waits on it forever
    if id munge >/dev/null 2>&1; then runuser -u munge -- /usr/sbin/munged 9>&-; else /usr/sbin/munged --force 9>&-; fi
fi

cat > /etc/slurm/slurm.conf <<CONF
# written by pbrl_torchrl scripts/slurm_local.sh: one node, localhost
ClusterName=pbrl-local
SlurmctldHost=${node}(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
JobRequeue=1
SlurmdTimeout=60
MinJobAge=600
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
NodeName=${node} NodeAddr=127.0.0.1 CPUs=${cpus} RealMemory=${mem} State=UNKNOWN
PartitionName=debug Nodes=${node} Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
printf 'ConstrainCores=no\n' > /etc/slurm/cgroup.conf

pgrep -x slurmctld >/dev/null || /usr/sbin/slurmctld 9>&-
pgrep -x slurmd >/dev/null || /usr/sbin/slurmd 9>&-
for _ in $(seq 1 30); do
    if ready; then
        echo "slurm_local: the cluster is up ($(sinfo -h -o '%N %c CPUs %T'))"
        exit 0
    fi
    scontrol update nodename="${node}" state=resume >/dev/null 2>&1 || true
    sleep 1
done
echo "slurm_local: slurmctld/slurmd did not come up; see /var/log/slurm/slurmctld.log and slurmd.log" >&2
exit 4
