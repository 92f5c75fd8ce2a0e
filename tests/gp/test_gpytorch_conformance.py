"""GPyTorch's own kernel test suite (``gpytorch.test.base_kernel_test_case``) on the DoG kernels.

``BaseKernelTestCase`` checks what every GPyTorch kernel promises: ``active_dims``, batch shapes of
the kernel and of the data, ``diag``, ``__getitem__`` / ``expand_batch``, pickling, dtype and
device.  Its data are standard-normal inputs of 2 to 10 columns, so the feature map here accepts
any width (row-wise, 3 features).

``AdjustedDoGKernel`` runs it with a fitted mismatch GP (so ḡ is not zero): on φ_sim
(``mismatch_space="phi"``), which does not depend on the input width.  It passes every test
except the two that build a kernel with a 2-D batch shape ``(3, 2)``: the adjusted kernel holds
one mismatch GP per member of a 1-D batch of BO runs and rejects other batch shapes by design
(``NotImplementedError``, asserted instead).  Batched *data* and 2-D batches reached by
``expand_batch`` and indexing work (``test_kernel_getitem_broadcast``).
"""

from __future__ import annotations

import unittest

import torch
from gpytorch.kernels import RBFKernel
from gpytorch.test.base_kernel_test_case import BaseKernelTestCase

from dogbo import AdjustedDoGKernel, DoGKernel


def features(X: torch.Tensor) -> torch.Tensor:
    """Three smooth row-wise features of inputs of any width (module level: kernels pickle)."""
    return torch.stack([torch.sin(X).sum(-1), X.square().sum(-1).sqrt(), X[..., 0]], dim=-1)


class TestDoGKernel(BaseKernelTestCase, unittest.TestCase):
    seed = 0

    def create_kernel_no_ard(self, batch_shape=None, **kwargs):
        # one lengthscale for all features (the "no ARD" variant); features counted by a probe call
        base = RBFKernel(batch_shape=torch.Size([]) if batch_shape is None else batch_shape)
        return DoGKernel(features, base_kernel=base, input_dim=2, batch_shape=batch_shape, **kwargs)

    def create_kernel_ard(self, num_dims, **kwargs):
        return DoGKernel(features, num_features=3, **kwargs)  # the default: RBF-ARD on the 3 features


class TestAdjustedDoGKernel(BaseKernelTestCase, unittest.TestCase):
    seed = 0

    def create_kernel_no_ard(self, batch_shape=None, **kwargs):
        batch_shape = torch.Size() if batch_shape is None else batch_shape
        kernel = AdjustedDoGKernel(features, num_features=3, batch_shape=batch_shape, mismatch_space="phi", **kwargs)
        g = torch.Generator().manual_seed(1)
        X = torch.rand(*batch_shape, 6, 2, generator=g, dtype=torch.float64)  # hardware trials
        kernel.update_mismatch(X, 6.0 * features(X) + torch.cos(3.0 * X[..., :1]))
        return kernel

    def test_the_mismatch_is_not_zero(self):
        kernel = self.create_kernel_no_ard(batch_shape=torch.Size([2]))
        x = torch.randn(2, 5, 4)
        assert kernel.mismatch_mean(x).abs().min() > 1e-3

    def test_smoke_double_batch_kernel_double_batch_x_no_ard(self):
        with self.assertRaises(NotImplementedError):
            self.create_kernel_no_ard(batch_shape=torch.Size([3, 2]))

    def test_kernel_getitem_double_batch(self):
        with self.assertRaises(NotImplementedError):
            self.create_kernel_no_ard(batch_shape=torch.Size([3, 2]))
