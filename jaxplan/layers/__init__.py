"""Volumetric wounds: the healthy skin rebuilt, wounds found by depth, a multi-layer fill (mm)."""
