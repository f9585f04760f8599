# overbench — the two set-up commands.
#   make run   creates .venv (if missing), installs, runs a short real pybullet benchmark, prints its leaderboard
#   make test  same venv plus the cluster extras (Ray, psycopg: tests/test_cluster.py), whole test suite
VENV    ?= .venv
PYTHON  ?= python3
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.overbench-installed
TEST_STAMP := $(VENV)/.overbench-test-extras
# pip prints one "Location ... is ignored" warning per package on some machines; keep installs quiet.
PIP     := $(PY) -m pip --disable-pip-version-check -q

QUICK_ALGOS ?= ddpg,mmddpg-8-avg,td3
QUICK_STEPS ?= 5000
QUICK_OUT   ?= results/quickstart

.PHONY: run test install clean-quickstart campaign

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "installing overbench into $(VENV) (torch==2.13.0 first, so no other torch is pulled) ..."
	@$(PIP) install torch==2.13.0 2>&1 | grep -v "is ignored" || true
	@$(PY) -W ignore -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"
	@$(PIP) install -e ".[dev]" 2>&1 | grep -v "is ignored" || true
	@$(PY) -c "import torch, bench, algorithms, suites, stable_baselines3, pybullet_envs_gymnasium" 2>/dev/null \
		|| (echo "install failed: see the pip output above"; exit 1)
	@touch $(STAMP)

run: $(STAMP)
	@$(VENV)/bin/bench run --suite pybullet --algos $(QUICK_ALGOS) --seeds 1 --steps $(QUICK_STEPS) \
		--eval-every 2500 --out $(QUICK_OUT) \
		--set start_steps=1000 update_after=1000 eval_episodes=3

# The cluster tests need Ray and a PostgreSQL driver (extras ray, postgres); `make run` stays without them.
# torch is installed already (above), so pip keeps it. The PostgreSQL server (initdb, pg_ctl) is the system's.
$(TEST_STAMP): $(STAMP) pyproject.toml
	@echo "installing the test extras (ray, psycopg) ..."
	@$(PIP) install -e ".[dev,ray,postgres]" 2>&1 | grep -v "is ignored" || true
	@$(PY) -W ignore -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"
	@$(PY) -c "import ray, psycopg" 2>/dev/null || (echo "install of the test extras failed: see above"; exit 1)
	@touch $(TEST_STAMP)

# The suite runs on TEST_WORKERS processes (pytest-xdist): tests are spread one by one, except those of one
# xdist_group (the cluster tests share one Ray cluster and one PostgreSQL server), which stay on one worker.
TEST_WORKERS ?= 2
test: $(TEST_STAMP)
	@$(VENV)/bin/python -m pytest tests -n $(TEST_WORKERS) --dist loadgroup --durations=15

# The committed campaign (results/campaign/, DESIGN §5): only this target adds runs there.
CAMPAIGN_OUT ?= results/campaign
campaign: $(STAMP)
	$(VENV)/bin/bench run --envs HopperBulletEnv-v0,HalfCheetahBulletEnv-v0 --algos ddpg,mddpg-5,mmddpg-8-avg,td3,sac \
		--seeds 2 --steps 30000 --eval-every 5000 --workers 2 --out $(CAMPAIGN_OUT) --campaign --no-leaderboard \
		--set start_steps=5000 eval_episodes=5
	$(VENV)/bin/bench plot --out $(CAMPAIGN_OUT)/plots
	$(VENV)/bin/bench leaderboard --out $(CAMPAIGN_OUT)

clean-quickstart:
	rm -rf $(QUICK_OUT)
