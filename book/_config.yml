# Jupyter Book 1.x configuration. Build: `bash book/build.sh` (see intro.md, "Building this book").
title: "dacsac-lite: depth, ego-motion and object motion from video"
author: the dacsac-lite authors
copyright: "2025"
only_build_toc_files: true
exclude_patterns: [_build, "**.ipynb_checkpoints", README.md]

execute:
  # `dacsac-lite book` executes every chapter itself (working directory notebooks/, solutions in);
  # jupyter-book only renders the stored outputs.
  execute_notebooks: "off"

parse:
  myst_enable_extensions: [amsmath, colon_fence, dollarmath]

sphinx:
  # sphinx-mathjax-offline: MathJax 3 copied into the HTML, so the pages show their mathematics without a network
  extra_extensions: [sphinx_exercise, sphinx-mathjax-offline]
  config:
    html_show_copyright: false
    nb_merge_streams: true
    # text/markdown outputs (display(Markdown(...))) parsed as MyST, so their tables and maths render
    # (the default, commonmark, has no tables: chapter 07's Table 1 showed as pipe text)
    nb_render_markdown_format: myst
    # chapters use their own headings ("00 — Welcome ..."); the exercises are numbered per page
    numfig: false

html:
  use_repository_button: false
  home_page_in_navbar: true
  extra_footer: "Built offline from the chapters in <code>notebooks/</code> by <code>book/build.sh</code>."

launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: ""
  thebe: false
