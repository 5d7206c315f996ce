"""A policy network that flies the moth: imitation (and DAgger) data labelled by the Ipopt MPC,
training and magnitude pruning through :mod:`nets`, and the pruned policy as a closed-loop
controller through the sparse inference path.

* ``_features.py``: the policy's inputs (translation-invariant) and labels.
* ``_data.py``: :class:`PolicyDataSpec`, :func:`policy_rollout` (one chunk), :func:`generate_policy_data`.
* ``_train.py``: :func:`train_policy` (nets: dense training, prune-and-retrain), :func:`build_policy`.
* ``_controller.py``: the policy file (:func:`save_policy`, :func:`load_policy`), :class:`PolicyController`.
* ``_teacher.py``: :class:`SQPTeacher` (the MPC problem by converged SQP: a fast labeller).
* ``_fly.py``: :func:`fly` (one flight with the summary and divergence check).
* ``_merge.py``: :func:`merge_policies` (K networks' exact average as one block-diagonal network).
"""

from ._controller import (
           POLICY_FORMAT,
           Policy,
           PolicyController,
           initial_w_prev,
           load_policy,
           order_for_kernel,
           save_policy,
)
from ._data import (
           NOISE_UNIT,
           PolicyDataSpec,
           generate_policy_data,
           plant_params,
           policy_rollout,
           read_policy_data,
)
from ._features import (
           FEATURE_SETS,
           controls_from_labels,
           labels_from_controls,
           policy_input_names,
           policy_inputs,
           transform_inputs,
)
from ._fly import DIVERGENCE_LIMITS, flight_summary, fly
from ._merge import merge_policies
from ._teacher import SQPTeacher
from ._train import (
           BuildConfig,
           PolicyTrainConfig,
           build_policy,
           data_phase_seeds,
           top_up_sparsity,
           train_policy,
)

__all__ = ["BuildConfig", "DIVERGENCE_LIMITS", "FEATURE_SETS", "NOISE_UNIT", "POLICY_FORMAT", "Policy",
           "PolicyController",
           "PolicyDataSpec", "PolicyTrainConfig", "SQPTeacher", "build_policy", "controls_from_labels",
           "data_phase_seeds",
           "flight_summary",
           "fly", "generate_policy_data", "initial_w_prev", "labels_from_controls", "load_policy",
           "merge_policies", "order_for_kernel",
           "plant_params", "policy_input_names", "policy_inputs", "policy_rollout", "read_policy_data",
           "save_policy", "top_up_sparsity", "train_policy", "transform_inputs"]
