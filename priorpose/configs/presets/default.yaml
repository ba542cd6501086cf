# The default estimator: the shipped PriorPose model (cpu-small, docs/model_zoo.md), the
# tabletop segmenter and the shipped category classifier, so that predict(frame) works with
# no masks or labels. `geometric` is the training-free alternative (see README).
backend: priorpose
checkpoint: ../../assets/models/priorpose-cpu-small.safetensors
priors: default
segmenter: tabletop
classifier: learned
n_points: 1024
crop_size: 224
min_points: 32
