"""Trained gait-selection policies: the folder format (:mod:`policies.loader`) and the shipped
policies."""
