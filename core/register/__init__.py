"""Cross-modal registration: contactless photos (camera model) and contact prints to the 3D finger.

One module per paper stage; see docs/pipeline/registration.md.
"""
