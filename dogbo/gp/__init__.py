"""The GP layer: DoG kernels on simulated features, the mismatch GP, feature tables, fast
cross-covariances and fitting helpers. Imports torch, GPyTorch and BoTorch only (no MuJoCo).

Modules: ``kernels`` (DoGKernel, AdjustedDoGKernel), ``mismatch`` (the adjusted kernel's
mismatch GP), ``features`` (feature-map protocol, FeatureTable), ``crosscov`` (one-shot
cross-covariances of a shared RBF), ``fit`` (lean marginal-likelihood fits), ``numerics``
(Cholesky, kernel unwrapping, chunked posterior means), ``compat`` (the private BoTorch and
GPyTorch names dogbo relies on, in one place).
"""
