"""Sensing and estimation: optical-flow sensor (analytic / rendered), filterpy EKF odometry, drift reports."""
