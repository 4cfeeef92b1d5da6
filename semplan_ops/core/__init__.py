"""Cross-cutting foundations: mesh I/O, geometry, geodesy, labels, parameters, errors."""
