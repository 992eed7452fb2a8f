"""Low-light enhancement with SCI and SCI+RICD: ``inference`` (a folder of images through
released or trained weights), ``train`` (self-supervised training), ``compare`` (the
no-reference and paired quality table), ``cli`` (``python -m ldc_jax.enhance``)."""

from ldc_jax.enhance.inference import enhance_image, load_weights, run

__all__ = ["enhance_image", "load_weights", "run"]
