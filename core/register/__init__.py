"""Cross-modal registration of a 3D finger: contact impressions (``contact``) and photos.

Each registration lives in its own module; this package holds no shared state.
"""
