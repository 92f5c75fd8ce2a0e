"""The private names of torch, GPyTorch, linear_operator and BoTorch that dogbo relies on, in one place.

Tested with torch 2.13.0, linear_operator 0.6.1, gpytorch 1.15.2 and botorch 0.18.1.  Every name
below starts with an underscore in its library: no deprecation cycle protects it, so a new release
may rename or remove it without notice.  When upgrading, run ``tests/gp/test_numerics.py`` first:
its compat test calls each of these on a tiny input and fails at the name that broke.

* ``botorch.acquisition.analytic._log_ei_helper`` -- log h(z) of LogEI, stable in the tails
  (the discrete LogEI over a grid, :mod:`dogbo.bo.acquisition`): :func:`log_ei_helper`;
* ``botorch.optim.utils.common._handle_numerical_errors`` -- what BoTorch's loss closures return
  for an evaluation that raised (:mod:`dogbo.gp.fit`): :func:`handle_numerical_errors`;
* ``BatchedMultiOutputGPyTorchModel._aug_batch_shape`` -- the leading shape of a batched model's
  hyperparameters, runs x outputs (:mod:`dogbo.gp.fit`): :func:`model_batch_shape`;
* ``torch.Tensor._version`` -- in-place edits of a cached input or of a feature table
  (:mod:`dogbo.gp.cache`, :mod:`dogbo.gp.features`): :func:`tensor_version`.

Public-named but internal interfaces dogbo also depends on (checked by the tests of the modules
that use them, not wrapped here): BoTorch's ``compute_custom_loss`` hook on the marginal
likelihood and its batched L-BFGS-B (``botorch.optim.batched_lbfgs_b.fmin_l_bfgs_b_batched``,
``botorch.optim.utils.numpy_utils.get_per_element_bounds``), used by :mod:`dogbo.gp.fit`;
GPyTorch's ``ExactGP.prediction_strategy.mean_cache`` (:mod:`dogbo.gp.mismatch`) and the way
``Kernel.__getitem__`` / ``expand_batch`` deep-copy a kernel and index every buffer
(:mod:`dogbo.gp.kernels`).

This module imports only torch, numpy and BoTorch.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from botorch.acquisition.analytic import _log_ei_helper
from botorch.optim.utils.common import _handle_numerical_errors

__all__ = ["TESTED_WITH", "handle_numerical_errors", "log_ei_helper", "model_batch_shape", "tensor_version"]

#: The versions these names were checked against.
TESTED_WITH = {"torch": "2.13.0", "linear_operator": "0.6.1", "gpytorch": "1.15.2", "botorch": "0.18.1"}


def log_ei_helper(z: torch.Tensor) -> torch.Tensor:
    r""":math:`\log h(z)`, :math:`h(z) = \varphi(z) + z\,\Phi(z)`: LogEI of a unit-variance Gaussian
    at standardised improvement ``z`` (any shape, float64 for accuracy in the tails)."""
    return _log_ei_helper(z)


def handle_numerical_errors(error: RuntimeError, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What BoTorch's loss closures return for an evaluation at ``x`` that raised ``error``:
    ``(value, gradient)``, NaN, for a ``NanError`` or a failed torch Cholesky; any other error
    (including linear_operator's ``NotPSDError``) is re-raised."""
    return _handle_numerical_errors(error, x=x, dtype=np.float64)


def model_batch_shape(model: Any) -> torch.Size:
    """Leading shape of a BoTorch model's hyperparameters: its batch shape, with the output
    dimension appended for a multi-output ``SingleTaskGP`` (``torch.Size()`` for other models)."""
    return getattr(model, "_aug_batch_shape", torch.Size())


def tensor_version(t: torch.Tensor) -> int:
    """torch's counter of in-place modifications of ``t`` (shared by its views)."""
    return t._version
