"""Route (paper 3.6): energy-weighted graph, ant colony optimisation, battery sorties."""
