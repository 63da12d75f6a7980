"""The paper's DDPG process controller (Spielberg et al., §2.2, §4, §5, §8, §9, Table 1)."""
