# The shipped PriorPose model followed by Open3D ICP refinement on its reconstructed shape.
backend: priorpose
checkpoint: ../../assets/models/priorpose-cpu-small.safetensors
priors: default
segmenter: tabletop
classifier: learned
refine: {name: icp}
