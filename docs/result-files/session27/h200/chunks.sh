#!/bin/bash
# The follow-up call of the same H200 lease (session 27): HRLConfig.update_chunk 2 and 8 timed
# by editing the default (hrl_config.py line 289) in the device's copy of the tree.
export PYTHONPATH=/tmp/site:$PWD XLA_PYTHON_CLIENT_PREALLOCATE=false HCLM_JAX_CACHE=/tmp/jaxcache
for c in 2 8; do
  sed -i "289s/update_chunk: int = [0-9]*/update_chunk: int = $c/" hclm_jax/algorithms/hrl_config.py
  timeout -k 5 255 python3 -m experiments.bench --what train --presets default --algorithms hclm \
    --online-rotations touched --push-maps needed --act-chunks preset --iters 20 \
    --out $OUT/bench_chunk$c.jsonl
done
