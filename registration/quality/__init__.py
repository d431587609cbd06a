"""Inspect: degeneracy from the Hessian's eigenvalues, the covariance, and the quality gates."""

from .covariance import covariance_from_hessian
from .degeneracy import Degeneracy, analyse_degeneracy
from .gates import evaluate_gates

__all__ = ["Degeneracy", "analyse_degeneracy", "covariance_from_hessian", "evaluate_gates"]
