"""HTTP routes of the planning service: decide, plan, safety (protected) and health (open)."""
