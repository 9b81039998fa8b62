"""Helpers the bottom packages (factory/, buffer/, learner/) share. Every module here imports
nothing of the project, so any layer may import it without breaking the layering."""
