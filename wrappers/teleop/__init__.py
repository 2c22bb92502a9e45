"""Teleop-replay imitation: a convolutional autoencoder (DCAE) and a time-delay network (TDNN) that replay and blend demonstrated motion."""
