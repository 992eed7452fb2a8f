"""Classical (non-learned) depth-completion baselines to compare LDCNet against.

``ip_basic``: IP-Basic (Ku, Harakeh and Waslander, CRV 2018), the inverted-depth
morphological pipeline on the CPU with OpenCV, in its "fast" and "multi-scale" modes.
"""
