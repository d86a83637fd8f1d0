"""Map data (ROS-free).

Dataset sources (nuScenes, Argoverse 2), ground truth cut from maps, lane graphs, the built-in
rigs and the nuScenes writers.
"""
