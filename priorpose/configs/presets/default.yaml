# The default estimator. Until the trained PriorPose checkpoint ships, the classical
# geometric backend (plugins/priorpose-geometric) is the default.
backend: geometric
priors: default
segmenter: tabletop
n_points: 1024
crop_size: 224
min_points: 32
