"""Mission export: MAVLink waypoints, QGroundControl plan, DJI WPML, GeoJSON."""
