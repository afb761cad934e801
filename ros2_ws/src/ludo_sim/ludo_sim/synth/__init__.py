"""Procedural 3-D synthetic LUDO world: scenes, vehicle meshes, a painter's rasteriser and a
writer that lays the result out exactly like ATRNet-LUDO (see ``ludo_sim.layout``).

Entry points: ``generate_world(out, preset, seed)`` (``ludo_sim.synth.world``) and the
``ludo dataset synth`` / ``ludo dataset preview`` commands (``ludo_sim.synth.cli``).
"""
