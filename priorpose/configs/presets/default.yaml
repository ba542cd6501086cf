# The default estimator: the shipped PriorPose model (cpu-small, docs/model_zoo.md) refined
# coarse to fine by the `align` refiner (docs/refinement.md), with the tabletop segmenter and
# the shipped category classifier, so that predict(frame) works with no masks or labels.
# It is `priorpose-align` plus the segmenter and classifier; chosen over `geometric` (the
# training-free alternative, see README) on the SynthNOCS val split.
backend: priorpose
checkpoint: ../../assets/models/priorpose-cpu-small.safetensors
priors: default
segmenter: tabletop
classifier: learned
refine: {name: align}
n_points: 1024
crop_size: 224
min_points: 32
