"""rbot_registration: Paired-point (Kabsch, Horn) and ICP registration with quality figures; the registration nodes."""
