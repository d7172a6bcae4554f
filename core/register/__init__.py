"""Cross-modal registration of a 3D finger: contact impressions (``contact``) and phone photos
(``contactless``, camera model), one module per paper stage; see docs/pipeline/registration.md.
"""
