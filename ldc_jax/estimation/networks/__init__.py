"""The networks of depth estimation (Flax NNX, NHWC): the ResNet encoders and torchvision
weights, STEPS's DispNet (with LDCNet's IAICD on its skips) and PoseNet, and RNW's
PatchGAN discriminator."""
