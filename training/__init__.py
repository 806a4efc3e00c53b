"""Offline training: stage 1 PPO teacher, stage 2 tactile/proprio students, evaluation."""
