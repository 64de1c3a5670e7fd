"""Tracked tissues of any space: a lab's segmented movie (label images or boundary skeletons)
turned into vertices and cells whose ids persist over time, the tracked-tissue format, pulses
found in the data."""
