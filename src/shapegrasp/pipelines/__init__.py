"""Runs that put the layers below together: evaluation and method comparison in the harness,
training-data generation, energy-model training and the energy map."""
