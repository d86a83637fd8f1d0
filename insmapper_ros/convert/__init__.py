"""Converters and generators that write dataset bags.

nuScenes and Argoverse 2 to MCAP, rendered procedural worlds, the bundled sample bags.
"""
