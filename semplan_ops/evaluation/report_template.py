"""The jinja2 template of report.html (rendered by `report_html.report_html`; autoescaped). A module, not a
data file, so the report asset's code version (`ops_code_version`) follows edits to it."""

TEMPLATE = """\
<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{{ title }}</title>
{{ head_script | safe }}
{{ style | safe }}
<script>{{ plotly_js | safe }}</script>
</head>
<body>
<h1>{{ title }}</h1>
<p id="summary">{{ summary }}</p>
{% if home %}<p id="home">Take-off and landing (home): {{ home.lat }}, {{ home.lon }} (WGS84 lat, lon),
{{ home.alt }} m above sea level; LOCAL x {{ home.x }} m, y {{ home.y }} m.</p>{% endif %}
<h2>Sorties</h2>
<table id="sortie-table"><thead><tr>{% for h in sortie_header %}<th>{{ h }}</th>{% endfor %}</tr></thead>
<tbody>{% for r in sortie_rows %}<tr>{% for c in r %}<td>{{ c }}</td>{% endfor %}</tr>{% endfor %}</tbody></table>
<h2>Comparison with the baselines</h2>
<table id="comparison-table"><thead><tr>{% for h in header %}<th>{{ h }}</th>{% endfor %}</tr></thead>
<tbody>{% for r in rows %}<tr>{% for c in r %}<td>{{ c }}</td>{% endfor %}</tr>{% endfor %}</tbody></table>
{% if acceptance %}<table id="acceptance-table"><thead><tr><th>target</th><th>value</th><th>limit</th><th>status</th></tr></thead>
<tbody>{% for a in acceptance %}<tr><td>{{ a.name }}</td><td>{{ a.value }}</td><td>{{ a.limit }}</td>
<td class="{{ 'ok' if a.ok else 'missed' }}">{{ 'met' if a.ok else 'missed' }}</td></tr>{% endfor %}</tbody></table>{% endif %}
<div class="lines">{{ lines }}</div>
{% for section in extra %}<h2>{{ section.title }}</h2>
<table class="extra"><thead><tr>{% for h in section.header %}<th>{{ h }}</th>{% endfor %}</tr></thead>
<tbody>{% for r in section.rows %}<tr>{% for c in r %}<td>{{ c }}</td>{% endfor %}</tr>{% endfor %}</tbody></table>
{% endfor %}
<h2>Route map</h2>
{{ divs["route-map"] | safe }}
<h2>Coverage and GSD per class</h2>
{{ divs["coverage-bars"] | safe }}
{{ divs["gsd-bars"] | safe }}
<h2>3D view</h2>
{{ divs["scene-3d"] | safe }}
<h2>Files</h2>
<table id="file-table"><thead><tr><th>file</th><th>open with</th></tr></thead>
<tbody>{% for name, app in files %}<tr><td>{{ name }}</td><td>{{ app }}</td></tr>{% endfor %}</tbody></table>
{{ ready_script | safe }}
</body>
</html>
"""
