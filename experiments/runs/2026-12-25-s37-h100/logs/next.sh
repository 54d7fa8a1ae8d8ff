#!/usr/bin/env bash
# Thirty-seventh session, second call: hammer gail's last iterations (callR.sh resumes it), then item 12's DAPG
# throughput at 4096 and 8192 trajectories, then item 14's profile_stages with and without deterministic ops.
T0=$(date +%s)
bash .gpu/callR.sh hammer-gail 250 x > $OUT/gail.call.log 2>&1
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=$PWD/runs/jaxcache
left() { echo $(( 500 - ($(date +%s)-T0) )); }
echo "bench_train start at $(( $(date +%s)-T0 )) s" > $OUT/bench.log
timeout $(( $(left) > 230 ? 230 : $(left) )) python3 experiments/bench_train.py --task hammer --methods dapg \
  --trajectories 4096,8192 --iterations 2 --out $OUT/bench_train_dapg.md >> $OUT/bench.log 2>&1
echo "rc $? at $(( $(date +%s)-T0 )) s" >> $OUT/bench.log
for D in 0 1; do
  F=""; [ $D = 1 ] && F="--xla_gpu_deterministic_ops=true"
  L=$(( $(left) / (2 - D) )); [ $L -lt 20 ] && break
  XLA_FLAGS=$F timeout $L python3 experiments/profile_stages.py --task hammer --method ours --eval-episodes 32 \
    --out $OUT/profile_stages_det$D.md >> $OUT/bench.log 2>&1
  echo "profile det=$D rc $? at $(( $(date +%s)-T0 )) s" >> $OUT/bench.log
done
tail -n 30 $OUT/bench.log; tail -n 5 $OUT/gail.call.log; nvidia-smi --query-gpu=name --format=csv,noheader
