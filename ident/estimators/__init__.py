"""Base-parameter estimators over :class:`ident.estimators.lsq.JointLSQ`: OLS, WLS, WLS-GA."""

from ident.estimators.common import Estimate
from ident.estimators.ga import GASettings, wls_ga
from ident.estimators.ols import ols
from ident.estimators.wls import wls

__all__ = ["Estimate", "GASettings", "ols", "wls", "wls_ga"]
