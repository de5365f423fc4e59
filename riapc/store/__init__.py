"""Files riapc keeps for itself: atomic writes (:mod:`riapc.store.atomic`) and the user cache of
results that are costly to compute and cheap to verify (:mod:`riapc.store.cache`).

The lowest layer above :mod:`riapc.errors`: numpy and the standard library only, so that every
layer (the model's reference, the experiments' outputs) can use it.
"""
