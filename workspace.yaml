load_from:
  - python_module:
      module_name: semplan_dag.definitions
      attribute: defs
      location_name: semplan
