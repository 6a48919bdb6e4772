#!/usr/bin/env bash
# A one-node Slurm cluster on this machine for `make test-slurm`: Debian's slurmctld, slurmd and munge.
# Idempotent: installs the packages when missing, writes /etc/slurm/slurm.conf only when there is none
# (or it is the one this script wrote), starts the daemons that are not running. Needs root or sudo.
# An existing Slurm configuration that this script did not write is never replaced: the test then
# uses that cluster as it is.
set -euo pipefail
if [ "$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO=sudo; else
  echo "error: the local Slurm cluster needs root or sudo" >&2; exit 1; fi
MARK="# written by ropa scripts/slurm_local.sh"
CONF=/etc/slurm/slurm.conf

missing=""
for p in slurm-wlm slurm-client munge; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "installing Debian packages:$missing"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
fi

if [ ! -f "$CONF" ] || head -1 "$CONF" | grep -qF "$MARK"; then
  node=$(slurmd -C | head -1)            # NodeName=… CPUs=… RealMemory=… as slurmd sees this machine
  host=$(hostname -s)
  tmp=$(mktemp)
  cat > "$tmp" <<EOF
$MARK
ClusterName=ropa-local
SlurmctldHost=$host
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
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
JobRequeue=1
MinJobAge=600
$node State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
  if ! cmp -s "$tmp" "$CONF" 2>/dev/null; then
    $SUDO install -m 0644 "$tmp" "$CONF"
    changed=1
  fi
  rm -f "$tmp"
fi
$SUDO mkdir -p /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge
$SUDO chown munge:munge /run/munge

if ! pgrep -x munged >/dev/null; then
  echo "starting munged"
  $SUDO runuser -u munge -- /usr/sbin/munged
fi
if [ "${changed:-0}" = 1 ] && pgrep -x slurmctld >/dev/null; then
  $SUDO scontrol reconfigure || true
fi
if ! pgrep -x slurmctld >/dev/null; then
  echo "starting slurmctld"
  $SUDO /usr/sbin/slurmctld
fi
if ! pgrep -x slurmd >/dev/null; then
  echo "starting slurmd"
  $SUDO /usr/sbin/slurmd
fi
# the node comes up idle within seconds
for _ in $(seq 1 60); do
  state=$(sinfo -h -o %t 2>/dev/null | head -1 || true)
  case "$state" in idle|mix|alloc) echo "slurm: node $(hostname -s) is $state"; exit 0 ;; esac
  sleep 1
done
echo "error: the Slurm node did not come up (state: ${state:-none}); see /var/log/slurm/" >&2
sinfo >&2 || true
exit 1
