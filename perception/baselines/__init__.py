"""Baselines the estimator is measured against (issue 5); here the classical, learning-free one."""

from perception.baselines.icp import IcpConfig, IcpEstimator
from perception.baselines.template import CategoryTemplate

__all__ = ["CategoryTemplate", "IcpConfig", "IcpEstimator"]
