"""Data helpers for tinyio-export (numpy only): the synthetic pedestrian/phone simulator in :mod:`.simulate`.

Real and simulated sequences share RoNIN's on-disk layout and are read with
:mod:`tinyio_runtime.ronin`.
"""
