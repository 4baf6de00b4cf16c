"""Copy of a BC run with its optimizer state zeroed (params kept), to carry it to a GPU."""
import json, shutil, sys
from pathlib import Path
import jax, numpy as np
from hclm_jax.training import checkpoints, bc_policy
from hclm_jax.training.bc_update import make_networks, abstract_train_state
src, dst = Path(sys.argv[1]), Path(sys.argv[2])
root = checkpoints.checkpoint_root(src)
config = bc_policy.config_from_checkpoint(root)
ck = checkpoints.CheckpointManager(root, None, metric=bc_policy.BEST_METRIC)
nets = make_networks(config.network, config.bc.learning_rate)
state, meta = ck.restore(abstract_train_state(nets), "best")
z = lambda t: jax.tree.map(lambda a: np.zeros_like(a), t)
state = state._replace(pick=state.pick._replace(opt_state=z(state.pick.opt_state)),
                       place=state.place._replace(opt_state=z(state.place.opt_state))) if hasattr(state, "_replace") else state.replace(pick=state.pick.replace(opt_state=z(state.pick.opt_state)), place=state.place.replace(opt_state=z(state.place.opt_state)))
dst.mkdir(parents=True)
for f in src.iterdir():
    if f.is_file(): shutil.copy(f, dst / f.name)
out = checkpoints.CheckpointManager(dst / "checkpoints", ck.config, metric=bc_policy.BEST_METRIC)
print(meta)
out.save(int(meta["step"]), state, {k: v for k, v in meta.get("metrics", {}).items()})
print("saved", dst)
