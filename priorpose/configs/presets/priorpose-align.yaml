# Coarse to fine: the shipped PriorPose model's pose seeds a shape-alignment search (the
# `align` refiner, docs/refinement.md) against its own reconstruction of the instance.
backend: priorpose
checkpoint: ../../assets/models/priorpose-cpu-small.safetensors
priors: default
segmenter: tabletop
classifier: learned
refine: {name: align}
