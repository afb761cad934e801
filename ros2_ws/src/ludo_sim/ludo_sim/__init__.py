"""ATRNet-LUDO dataset I/O and validation, synthetic world generator, AOD grid/action/reward
semantics and environment, replay simulator node."""
