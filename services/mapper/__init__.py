"""Mapper service: the SemExp semantic map from depth, labels and pose."""
