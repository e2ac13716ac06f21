# pre-commit hooks for asset repositories (see docs/pipeline.md, "pre-commit").
# In the asset repository's .pre-commit-config.yaml:
#   - repo: <this repository's URL>
#     rev: <a tag or commit>
#     hooks:
#       - id: kfusd-check
#         # args: [--max-error, 0.5mm, --max-savings, "0.05"]   # or [tool.kfusd] / kfusd.toml in the asset repo
- id: kfusd-check
  name: kfusd check (animation keys already thinned)
  description: >-
    Fails when a USD or glTF animation could still shed more than the policy's share of its keys at the error
    tolerance (default 20% at 1mm): run `kfusd compress --in-place` on it. Reads kfusd.toml / [tool.kfusd].
  entry: kfusd check
  language: python
  files: '\.(usd|usda|usdc|usdz|glb|gltf)$'
  types: [file]
