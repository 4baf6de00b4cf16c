"""Typed configuration of HCLM's hierarchical RL (paper sections IV-D to IV-F, V-B; DESIGN section 8).

Every constant the paper leaves open is a field here with a documented default. Each field's
docstring line says whether the value is the **paper's** or **ours** (chosen here because the
paper gives none). All dataclasses are frozen and hashable, so they can be passed to ``jit`` as
static arguments; bad values fail at construction with a ``ValueError`` naming the field.

High-level action indices (the order of DLAN's two high-level Q values) also live here:
``HIGH_LEVEL_PUSH = 0``, ``HIGH_LEVEL_PICK_PLACE = 1`` (the paper's order {push, pick&place}).
"""
from __future__ import annotations

import dataclasses
import fractions
import math
from typing import Literal

from hclm_jax import config_checks as check
from hclm_jax.workspace import HIGH_LEVEL_PICK_PLACE, HIGH_LEVEL_PUSH, NUM_HIGH_LEVEL_ACTIONS  # noqa: F401 (re-exported)

HIGH_LEVEL_MODES = ("learned", "implicit-greedy", "alternating")  # ``HRLConfig.high_level``
ONLINE_ROTATIONS = ("touched", "all")  # ``HRLConfig.online_rotations``
PUSH_MAPS = ("push-transitions", "batch", "needed")  # ``HRLConfig.push_maps``

SEQNormalisation = Literal["peak1", "paper"]
SEQ_NORMALISATIONS = ("peak1", "paper")
SEQRegion = Literal["behind", "square"]
SEQ_REGIONS = ("behind", "square")


@dataclasses.dataclass(frozen=True)
class SEQConfig:
    """Spatially Extended Q-update (paper section IV-E, eqs. Filter, Y_t^u, delta_t^u).

    The region behind the executed push pixel is x in [-k_x, 0], |y| <= k_y (integer pixel
    offsets in the push's own frame, x along the push), i.e. ``k_x + 1`` by ``2 k_y + 1`` pixels:
    the paper calls ``k_x`` the region's width, but its inequality ``-k_x <= x <= 0`` holds
    ``k_x + 1`` integers, and we follow the inequality.

    Attributes:
      sigma_x: Gaussian std along the push, pixels. Ours: 4.0 (= k_x / 2, so the far end of the
        region gets exp(-2) = 0.135 of the peak).
      sigma_y: Gaussian std across the push, pixels. Ours: 1.5 (= k_y / 2, same edge weight).
      k_x: region length behind the push point, pixels. Ours: 8 (2.5 cm at 3.125 mm/pixel, a
        sixth of the 15 cm push, so the hypothetical pushes sweep almost the same path).
      k_y: region half-width, pixels. Ours: 3 (about 1 cm each side, a quarter of a 4 cm block).
      kappa: degradation factor for the two neighbouring angle bins. Ours: 0.5 (a push 30 deg
        off still moves the same objects, but less predictably).
      normalisation: ``"peak1"`` (default, ours): Filter = exp(-x^2/2 sigma_x^2 - y^2/2
        sigma_y^2), so the executed pixel's target is exactly R_t + gamma eta max Q, the TD
        target of a plain DQN, and the filter only spreads it, never rescales it. ``"paper"``:
        the paper's Filter with its 1/(2 pi sigma_x sigma_y) factor, which makes the executed
        pixel's target R_t / (2 pi sigma_x sigma_y) (0.027 R_t with the defaults) while the
        bootstrap term stays unscaled, so push rewards would count about 40x less than in the
        high level; kept for the ablation of that choice.
      region: ``"behind"`` (SEQ, the paper's method): the Gaussian-weighted rectangle behind
        the push point described above. ``"square"``: RoManNet's TPG as the HCLM paper
        describes it ("the loss for all pixels within a square region centered around the
        selected pixel"): |x| <= k_x, |y| <= k_y, every pixel with the executed pixel's target
        (Filter = 1; ``sigma_*`` and ``normalisation`` unused). ``TPG_CONFIG`` holds our TPG
        constants.
    """

    sigma_x: float = 4.0
    sigma_y: float = 1.5
    k_x: int = 8
    k_y: int = 3
    kappa: float = 0.5
    normalisation: SEQNormalisation = "peak1"
    region: SEQRegion = "behind"

    def __post_init__(self):
        for name in ("sigma_x", "sigma_y"):
            check.real(self, name, 0, low_open=True, unit="pixels")
        for name in ("k_x", "k_y"):
            check.non_negative_int(self, name, note="pixels")
        check.real(self, "kappa", 0, 1)
        check.one_of(self, "normalisation", SEQ_NORMALISATIONS)
        check.one_of(self, "region", SEQ_REGIONS)


# RoManNet's TPG push update (the RoManNet-demo baseline). Ours: a 5 x 5 pixel square (about
# 1.6 cm, under half a 4 cm block, at 3.125 mm/pixel): the paper gives no size.
TPG_CONFIG = SEQConfig(k_x=2, k_y=2, kappa=0.0, region="square")


@dataclasses.dataclass(frozen=True)
class ExplorationConfig:
    """Epsilon-greedy exploration (paper section IV-F, "Hybrid Training Method").

    Attributes:
      push_epsilon_start: push-option epsilon at the start of training. Paper: 0.5.
      push_epsilon_end: push-option epsilon after annealing. Paper: 0.1.
      push_epsilon_decay_epochs: epochs over which the push epsilon falls linearly from start to
        end (fractional epochs allowed; constant at ``push_epsilon_end`` afterwards). Ours: 10.0,
        half of the default 20 epochs, so the second half trains near-greedy pushes. The paper
        says only "anneal".
      high_level_epsilon_train: high-level epsilon during training. Paper: 1.0 (the high level
        explores uniformly and is learned off-policy).
      high_level_epsilon_eval: high-level epsilon in validation/test. Ours: 0.0 (greedy).
      push_epsilon_eval: push epsilon in validation/test. Ours: 0.0 (greedy).
      random_push_on_objects: if True, a random push starts only at a pixel whose height exceeds
        ``object_height_threshold`` (falls back to any pixel when there is none). Ours: True; a
        push started on empty table rarely lowers any object, so it is wasted exploration.
      object_height_threshold: metres above the table that count as "object". Ours: 0.005 (below
        every object height in the tasks, the thinnest being 1 cm boxes; above rendering noise).
    """

    push_epsilon_start: float = 0.5
    push_epsilon_end: float = 0.1
    push_epsilon_decay_epochs: float = 10.0
    high_level_epsilon_train: float = 1.0
    high_level_epsilon_eval: float = 0.0
    push_epsilon_eval: float = 0.0
    random_push_on_objects: bool = True
    object_height_threshold: float = 0.005

    def __post_init__(self):
        for name in ("push_epsilon_start", "push_epsilon_end", "high_level_epsilon_train",
                     "high_level_epsilon_eval", "push_epsilon_eval"):
            check.real(self, name, 0, 1)
        check.real(self, "push_epsilon_decay_epochs", 0, note="epochs")
        check.boolean(self, "random_push_on_objects")
        check.real(self, "object_height_threshold", 0, unit="m")


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Proportional prioritized replay (paper section IV-F cites Schaul et al., PER).

    Attributes:
      buffer_size: transitions kept. Ours: 10_000 (all transitions of the default 20 x 100
        episodes at about 5 steps each; about 0.5 MB per transition when o_tm1 and o_t are both
        stored as uint8 RGB + float16 height at 320x160, so about 5 GB).
      batch_size: transitions per update. Ours: 8 (each one runs DLAN on 12 rotations of o_tm1
        and of o_t, so 8 transitions are about 200 image passes per update).
      min_size: transitions required before the first update. Ours: 32.
      alpha: priority exponent, P(i) = p_i^alpha / sum_k p_k^alpha. Ours: 0.6 (Schaul et al.'s
        proportional variant).
      beta_start: importance-sampling exponent at the start. Ours: 0.4 (Schaul et al.).
      beta_end: importance-sampling exponent at the end of training, annealed linearly over all
        epochs. Ours: 1.0 (Schaul et al.).
      priority_eps: added to |TD error| so that no stored transition has zero priority. Ours: 1e-6.
    """

    buffer_size: int = 10_000
    batch_size: int = 8
    min_size: int = 32
    alpha: float = 0.6
    beta_start: float = 0.4
    beta_end: float = 1.0
    priority_eps: float = 1e-6

    def __post_init__(self):
        check.positive_int(self, "buffer_size")
        check.positive_int(self, "batch_size")
        check.integer(self, "min_size", 1, self.buffer_size, note="at most buffer_size")
        check.real(self, "alpha", 0)
        for name in ("beta_start", "beta_end"):
            check.real(self, name, 0, 1)
        check.real(self, "priority_eps", 0)


@dataclasses.dataclass(frozen=True)
class HRLConfig:
    """Hierarchical RL of DLAN with frozen pick/place options (paper sections IV-D to IV-F, V-B).

    Attributes:
      gamma: discount for both levels (bootstrapped only when R_t > 0 through eta). Ours: 0.5,
        VPG's value (the push Q-learning SEQ extends); with eta the bootstrap only chains
        successful steps, and 0.5 keeps Q within about twice the largest reward.
      tau: TSUS threshold, in epochs (0-based epoch n; stage one while n < tau). Ours: 5, a
        quarter of the default epochs, by when the push epsilon has fallen halfway.
      learning_rate: Adam step size for DLAN. Ours: 1e-4 (the Transporter/BC value of DESIGN
        section 8).
      flat_optimizer: DLAN's Adam over one flat vector of its trainable parameters
        (``bc.make_optimizer(..., flat=True)``; see ``bc.BCConfig.flat_optimizer``): the same
        updates with far fewer kernels and buffers. Ours; default False (per-leaf).
      huber_delta: Huber loss threshold for both TD losses. Ours: 1.0 (the usual DQN value;
        rewards lie in [-1, 1]).
      epochs: training epochs. Ours: 20.
      episodes_per_epoch: training episodes per epoch. Ours: 100.
      validation_episodes: episodes on validation seeds after each epoch. Paper: 100.
      test_episodes: episodes on test seeds for the best checkpoint. Paper: 100.
      updates_per_step: gradient updates per world-step (per transition added), a positive
        number: ``updates_at`` spreads a fractional rate evenly over the batched env steps
        (0.5 at one world: one update every second step). Ours: 1 (the paper gives no value);
        the ``default`` preset's is 0.11 on the long-horizon tasks
        (``hclm_config.LONG_HORIZON_UPDATES_PER_STEP``, so that their protocol fits one GPU
        lease).
      target_update_period: gradient updates between hard copies of the online DLAN parameters
        into the target parameters used for max_a' Q(o_t, a'). Ours: 100. The paper does not say
        whether it uses a target network.
      push_reward_weight: W(push) of the STP reward. Paper: 0.75.
      pick_place_reward_weight: W(pick&place) of the STP reward. Paper: 1.0.
      task_failure_reward: reward of a step that makes the task unrecoverable (a target left the
        workspace), in place of STP's. Ours (the paper gives none): -1.0, see
        ``EnvConfig.task_failure_reward``.
      seq: SEQ constants.
      exploration: epsilon schedules.
      replay: prioritized replay.
      use_tsus: False = the "HCLM w/o TSUS" ablation (paper Table IV): the TSUS gate is 1 for
        every transition. Paper's method: True.
      use_seq: False = the "HCLM w/o SEQ" ablation (paper Table IV): the push target covers the
        executed pixel alone (``effective_seq``: k_x = k_y = 0, kappa = 0), a plain DQN update
        of the push map. Paper's method: True.
      high_level: how push vs pick&place is chosen (one of ``HIGH_LEVEL_MODES``).
        ``"learned"`` (HCLM): DLAN's high-level branch, trained on the TSUS-gated target.
        ``"implicit-greedy"`` (the "HCLM w/o hierarchical policy" ablation of Table IV, "same as
        RoManNet"): no high-level Q is learned; a greedy step pushes when the push maps' maximum
        exceeds the pick&place option's value (``hrl_train.valued_option``; for a BC option
        the pick attention's largest softmax probability, ours) and picks&places otherwise;
        exploration steps still draw the primitive with the high-level epsilon, so that the
        push branch trains on the same kind of data as HCLM's. ``"alternating"`` (the high
        level of the RoManNet-demo baseline, paper V-B): pick&place on even steps, push on odd
        steps, in training and test; no high-level Q is learned. Paper's method: "learned".
      online_rotations: which push rotations the update's ONLINE forward/backward pass computes
        (``hrl.online_outputs``). ``"touched"`` (default, ours): only the bins the SEQ loss can
        touch, the executed bin k and its neighbours k -+ 1 (3 of K = 12 rotated copies per
        transition), plus one encoder pass of the unrotated input for the high-level head; the
        loss, its gradient and the priorities equal those of ``"all"`` (every bin, as DLAN's
        forward gives them) to float tolerance (tests/test_hrl_update.py), at about a third of
        the FLOPs and activation memory. The logged ``train/q_push_max`` is then the maximum
        over the computed bins only. With K < 3 both modes compute every bin.
      push_maps: which transitions of a sampled batch get push maps in the update (online
        and target; ``hrl.hrl_loss``). ``"batch"`` (default): every transition's, in one
        batched pass. ``"push-transitions"`` (ours): only those whose
        high-level action was push; each transition of the batch runs in turn
        (``jax.lax.map``), and a pick&place transition runs the high-level head alone, online
        and target (``X(a) = 0`` gives its push loss and push TD error nothing to read, and the
        SEQ bootstrap max_a' Q_u(o_t, a') enters only push targets). The loss, gradient and
        priorities equal those of ``"batch"`` to float tolerance (tests/test_hrl_update.py);
        the work falls with the share of pick&place transitions in the sampled batches
        (0.42-0.44 in session 14's cpu-preset HCLM run: its ``train/push_fraction``,
        prioritized replay favouring pushes), but XLA:CPU compiles the update about 3.5 times
        slower (docs/design-notes.md "Push maps for push transitions only"), and on an H200 the
        default preset's update ran 4.89 updates/s against 11.3 with "batch" (the transitions in
        turn launch more, smaller kernels; docs/results.md session 22). "batch" is the
        small and cpu presets' (and the reference the other modes are tested against); the
        default preset's is "needed", below. The logged ``train/q_push_max`` is then the mean over
        the batch's push transitions. ``"needed"`` (ours, issue 12 item 2): batched like
        ``"batch"`` but only the rows each pass's output enters: the online push maps of the
        push transitions and the target push maps of the push transitions that bootstrap
        (``q_targets.bootstrap_weight`` > 0: r_t > 0 and not done; every other row's
        max_a' Q_u(o_t, a') is multiplied by 0), ``update_chunk`` rows per pass, the needed
        rows first, a pass skipped when none of its rows is needed (``hrl.run_needed``); the
        high-level heads run on every row. Same loss, gradient and priorities as ``"batch"``
        (tests/test_hrl_update.py); the work depends on the batch (docs/design-notes.md
        "Only the rows each pass needs").
      update_chunk: rows per network pass of ``push_maps="needed"``, >= 1. Ours: 4, half the
        ``default`` batch of 8: at the cpu-preset shares (0.56 push, 0.25 bootstrapping
        pushes) the target pass of a batch of 8 then skips at least one of its two chunks 97 %
        of the time and the online pass 50 %, while each pass still holds 4 x 12 rotated
        images for the GPU. Timed at the default preset on one H200 (session 27): 13.07
        updates/s at 4, 10.57 at 2, 10.86 at 8 (``"batch"``: 11.53).
      act_chunk: how a batched decision runs its networks (``hrl_runtime.policy_step``). 0
        (default): DLAN's high level and every rotated push map, and the pick&place option, on
        every world, in one batched pass each (``hrl.act``), whatever each world then executes.
        N > 0 (ours; the ``cpu`` preset's 1, ``default``'s 8): the high level on every world
        (one unrotated pass), then the option only on the worlds that chose pick&place and the
        push maps only on the worlds that execute a greedy push (exploring pushes and
        pick&places need none), N worlds per pass (``hrl.map_needed``: a loop with as many
        passes as needed). The executed actions are those of 0 to float rounding
        (tests/test_hrl_update.py); only a pick&place transition's stored push (k, u, v),
        which no loss reads (X(a) = 0), differs. Ignored (every world) with
        ``high_level="implicit-greedy"``, which compares every world's push maps with the
        option's value.
      pick_place_failure_bootstrap: True = a pick&place that earns R_t <= 0 without ending the
        episode still bootstraps in the HIGH-LEVEL target, y_t^H = R_t + gamma * max_a'
        Q_H(o_t, a') (eta taken as 1 for pick&place only; pushes and the push map keep the
        paper's eta). A stated departure from the paper (ours, off by default): with a weak
        pick&place option (about 1 success in 10 attempts in the cluttered scenes at CPU scale)
        eta makes Q_H(pick&place) about the option's success rate while a push that lowers an
        object earns 0.75 plus a bootstrap, so the greedy high level pushes to the step limit;
        a failed but recoverable pick&place leaves the episode going, and this counts what is
        left of it (docs/design-notes.md "A bootstrap after a failed pick&place").
    """

    gamma: float = 0.5
    tau: int = 5
    learning_rate: float = 1e-4
    flat_optimizer: bool = False
    huber_delta: float = 1.0
    epochs: int = 20
    episodes_per_epoch: int = 100
    validation_episodes: int = 100
    test_episodes: int = 100
    updates_per_step: float = 1
    target_update_period: int = 100
    push_reward_weight: float = 0.75
    pick_place_reward_weight: float = 1.0
    task_failure_reward: float = -1.0
    seq: SEQConfig = dataclasses.field(default_factory=SEQConfig)
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    use_tsus: bool = True
    use_seq: bool = True
    high_level: str = "learned"
    online_rotations: str = "touched"
    push_maps: str = "batch"
    act_chunk: int = 0
    update_chunk: int = 4
    pick_place_failure_bootstrap: bool = False

    @property
    def effective_seq(self) -> SEQConfig:
        """The SEQ constants the update uses: ``seq``, or a one-pixel region if not ``use_seq``."""
        if self.use_seq:
            return self.seq
        return dataclasses.replace(self.seq, k_x=0, k_y=0, kappa=0.0)

    @property
    def learns_high_level(self) -> bool:
        """Whether DLAN's high-level branch is trained (only in the ``"learned"`` mode)."""
        return self.high_level == "learned"

    def __post_init__(self):
        check.one_of(self, "high_level", HIGH_LEVEL_MODES)
        check.one_of(self, "online_rotations", ONLINE_ROTATIONS)
        check.one_of(self, "push_maps", PUSH_MAPS)
        for name in ("use_tsus", "use_seq", "pick_place_failure_bootstrap", "flat_optimizer"):
            check.boolean(self, name)
        check.real(self, "gamma", 0, 1, high_open=True)
        check.non_negative_int(self, "tau", note="epochs")
        for name in ("learning_rate", "huber_delta", "push_reward_weight",
                     "pick_place_reward_weight"):
            check.real(self, name, 0, low_open=True)
        for name in ("epochs", "episodes_per_epoch", "validation_episodes", "test_episodes",
                     "target_update_period", "update_chunk"):
            check.positive_int(self, name)
        check.real(self, "updates_per_step", 0, low_open=True, note="per world-step")
        check.non_negative_int(self, "act_chunk", note="worlds per pass; 0 = every world")
        check.real(self, "task_failure_reward", high=0)
        for name, kind in (("seq", SEQConfig), ("exploration", ExplorationConfig),
                           ("replay", ReplayConfig)):
            check.instance_of(self, name, kind)


def updates_at(env_step: int, updates_per_step: float, num_envs: int) -> int:
    """Gradient updates after batched env step ``env_step`` (0-based, counted over the run) of
    ``num_envs`` worlds: ``floor((t + 1) r) - floor(t r)`` with ``r = updates_per_step *
    num_envs`` taken as an exact fraction, so that after T steps ``floor(T r)`` updates have
    run. A whole ``r`` gives ``r`` at every step (the schedule of an integer
    ``updates_per_step``); ``r = 0.4`` gives 0, 0, 1, 0, 1, 0, 0, 1, 0, 1, ..."""
    rate = fractions.Fraction(updates_per_step).limit_denominator(10 ** 6) * int(num_envs)
    t = int(env_step)
    return math.floor((t + 1) * rate) - math.floor(t * rate)
