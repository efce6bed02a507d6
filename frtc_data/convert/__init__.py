"""Teleop recordings to LeRobot datasets: image decoding, resampling, the dataset sink."""
