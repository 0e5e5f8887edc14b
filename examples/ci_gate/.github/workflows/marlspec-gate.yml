name: marlspec gate
on:
  pull_request:
  push:
    branches: [main]

permissions:
  contents: read
  checks: write  # the JUnit report action posts a check run

jobs:
  gate:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install
        run: |
          pip install marlspec
          pip install -e .
          mkdir -p reports
      - name: Gate (pytest with the marlspec fixtures)
        run: pytest --junitxml=reports/pytest.xml
      - name: Certify the env (CLI)
        if: ${{ !cancelled() }}
        run: marlspec check gate_demo.envs:make_env --junit reports/check-env.xml
      - name: Certify the agent (CLI)
        if: ${{ !cancelled() }}
        run: marlspec check-agent gate_demo.agents:make_good_agent --env gate_demo.envs:make_env --junit reports/check-agent.xml
      - name: Upload the JUnit reports
        if: ${{ !cancelled() }}
        uses: actions/upload-artifact@v4
        with:
          name: marlspec-reports
          path: reports/
      - name: Publish the test report
        if: ${{ !cancelled() }}
        uses: mikepenz/action-junit-report@v5
        with:
          report_paths: reports/*.xml
