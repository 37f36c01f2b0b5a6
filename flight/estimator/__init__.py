"""State estimators: the Crazyflie's error-state Kalman filter and the Mahony filter."""
