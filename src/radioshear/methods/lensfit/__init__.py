r"""``lensfit``: Bayesian exponential-profile fitting in the visibility domain (RadioLensfit).

RadioLensfit (Rivi et al. 2016; Rivi & Miller 2018; reference section 3.1.2) fits an
exponential galaxy model directly to the visibilities.  radioshear's implementation keeps
its model and likelihood, reduces the data to a source-sized uv grid, marginalises the
nuisance parameters analytically or by deterministic quadrature, and gives both a
maximum-likelihood and a posterior-mean ellipticity (reduced shear g,
:mod:`radioshear.conventions`) for every source.  The derivation (model, data reduction,
marginalisation, estimators, weight, flags) is in ``docs/methods.md``, section lensfit.

Modules
-------
:mod:`.params`
    :class:`LensfitParams`, the accuracy settings (one frozen object).
:mod:`.cells`
    Data reduction: :func:`reduce_visibilities` -> :class:`Cells`.
:mod:`.fit`
    The maximum-likelihood fit (:func:`fit_ml`).
:mod:`.priors`, :mod:`.posterior`
    The population's priors; the marginal likelihood of g and the posterior mean.
:mod:`.method`
    :class:`LensFit`, the ``lensfit`` shape method.
:mod:`.field`, :mod:`.field_samples`, :mod:`.field_reference`
    :func:`fit_field`, :func:`fit_field_ms`: several sources of one pointing (the samples
    prepared once, :class:`FieldSamples`); :func:`fit_field_reference`, the old path.
:mod:`.kernels`, :mod:`.field_kernels`, :mod:`.field_facets`
    The numba kernels.
"""

from .cells import Cells, pixel_window, reduce_visibilities
from .field import fit_field, fit_field_ms, predict_source, radec_to_lm
from .field_reference import fit_field_reference
from .field_samples import FieldSamples, SourceModel
from .fit import MLFit, fit_ml, initial_guess, logsumexp, node_statistics, normal_equations
from .method import ESTIMATORS, FitResult, LensFit
from .params import DEFAULT_PARAMS, LensfitParams
from .posterior import (
    Posterior,
    alpha_nodes,
    log_evidence,
    log_flux_marginal,
    log_likelihood_g,
    posterior,
)
from .priors import EllipticityPrior, Priors, SizePrior, lensfit_weight, population_config

__all__ = ["LensFit", "LensfitParams", "DEFAULT_PARAMS", "FitResult", "Cells", "Priors",
           "SizePrior", "EllipticityPrior", "MLFit", "Posterior", "reduce_visibilities",
           "pixel_window", "normal_equations", "node_statistics", "initial_guess", "fit_ml",
           "logsumexp", "log_flux_marginal", "alpha_nodes", "log_evidence",
           "log_likelihood_g", "posterior", "lensfit_weight", "population_config",
           "fit_field", "fit_field_ms", "fit_field_reference", "FieldSamples", "SourceModel",
           "radec_to_lm", "predict_source", "ESTIMATORS"]
