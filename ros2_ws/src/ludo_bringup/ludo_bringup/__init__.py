"""How the LUDO stack is started: the ludo CLI, node orchestrator, default parameter YAMLs,
end-to-end demo, ludo doctor."""
