"""The wheel-loader family: a compact articulated loader at a granular pile (pile-loading paper, 001)."""
