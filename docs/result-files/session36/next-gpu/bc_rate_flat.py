"""Session 36's GPU check of a lever against a host-bound update (issue 12): session 34's
``bc_rate.py`` with Adam over one flat vector of each network's parameters
(``optax.flatten(optax.adam(lr))``) instead of one Adam per parameter leaf. The update's math
is the same (Adam is elementwise); the update's arguments shrink from 1767 buffers to 599 and
XLA:CPU's program of the default two-stream update from 4433 fusions to 3375
(``docs/result-files/session36/cpu/hlo_count.txt``; the parameters agree to 3e-8 after 3
steps: ``flat_adam_check.txt`` there). A faster rate
than ``bc_rate.py``'s on the same GPU says the host's per-kernel and per-buffer work is what
limits the two-stream update there.

    python3 bc_rate_flat.py OUT.jsonl two-stream:BLOCKS:PER_BLOCK[:PRESET]
"""
import os
import sys

import optax

from hclm_jax.algorithms import bc

bc.make_optimizer = lambda learning_rate, params: optax.flatten(optax.adam(learning_rate))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                                "session34", "gpu"))
import bc_rate  # noqa: E402

if __name__ == "__main__":
    bc_rate.main(*sys.argv[1:])
