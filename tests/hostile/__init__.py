"""Hostile inputs for the tests (README.md): generators of images, bundles and pickles, made at test time."""
