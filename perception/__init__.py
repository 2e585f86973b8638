"""RFMPose: category-level 6D pose estimation by Riemannian flow matching on SO(3) x R^3.

Kept light on import: ``from perception.estimator import PoseEstimator`` pulls in torch.
"""
