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

# The committed campaign (results/campaign/, DESIGN §5): only these targets add runs there. Two parts, one per
# suite, each resumable (the run DB keeps every finished run; re-running a part skips them) and each worth a
# commit when done (CAMPAIGN_COMMIT=1 commits results/campaign after each part). The budget is the variables
# below: the same steps for every algorithm, CAMPAIGN_SEEDS >= 5. 30k steps, evaluations every 5k with 5
# episodes and 5k random start steps are the settings of the first campaign, so its runs are reused.
# `make campaign-estimate` prints the CPU-hours and wall time of both parts (bench run --estimate) first.
CAMPAIGN_OUT      ?= results/campaign
CAMPAIGN_ALGOS    ?= all
CAMPAIGN_STEPS    ?= 30000
CAMPAIGN_SEEDS    ?= 5
CAMPAIGN_EVAL     ?= 5000
CAMPAIGN_WORKERS  ?= 2
CAMPAIGN_SET      ?= start_steps=5000 eval_episodes=5
CAMPAIGN_COMMIT   ?= 0
CAMPAIGN_GRID      = --algos $(CAMPAIGN_ALGOS) --seeds $(CAMPAIGN_SEEDS) --steps $(CAMPAIGN_STEPS) \
                     --eval-every $(CAMPAIGN_EVAL) --workers $(CAMPAIGN_WORKERS) --out $(CAMPAIGN_OUT) --campaign \
                     --set $(CAMPAIGN_SET)
BENCH             := $(VENV)/bin/bench

.PHONY: campaign-estimate campaign-pybullet campaign-mujoco campaign-report campaign-paper campaign-paper-estimate
campaign: campaign-pybullet campaign-mujoco campaign-report

campaign-estimate: $(STAMP)
	$(BENCH) run --suite pybullet $(CAMPAIGN_GRID) --estimate
	$(BENCH) run --suite mujoco $(CAMPAIGN_GRID) --estimate

campaign-pybullet campaign-mujoco: campaign-%: $(STAMP)
	$(BENCH) run --suite $* $(CAMPAIGN_GRID) --no-leaderboard --no-progress
	@if [ "$(CAMPAIGN_COMMIT)" = 1 ]; then $(CAMPAIGN_REPORT) && git add $(CAMPAIGN_OUT) results/README.md && \
		git commit -m "campaign: $* part ($(CAMPAIGN_STEPS) steps, $(CAMPAIGN_SEEDS) seeds)"; fi

# Tables, figures and findings from the database alone (no run): regenerate them after any part.
# (No $(MAKE) in a recipe line above: `make -n` runs such lines, and that one commits.)
CAMPAIGN_REPORT = $(BENCH) plot --out $(CAMPAIGN_OUT)/plots && $(BENCH) leaderboard --out $(CAMPAIGN_OUT) && \
                  $(BENCH) findings --out $(CAMPAIGN_OUT) --readme results/README.md
campaign-report: $(STAMP)
	$(CAMPAIGN_REPORT)

# The paper's protocol (1e6 steps, 10 seeds, evaluations every 5k with 10 episodes: the config defaults) on a
# Ray cluster: make campaign-paper RAY_ADDRESS=HEAD:6379 PAPER_DB=postgresql://… PAPER_CHECKPOINTS=/shared/…
# PAPER_WORKERS is the cluster's CPU count (for the wall-time estimate printed before the grid starts).
PAPER_OUT         ?= results/campaign-paper
PAPER_STEPS       ?= 1000000
PAPER_SEEDS       ?= 10
PAPER_WORKERS     ?= 64
PAPER_DB          ?= sqlite:///$(PAPER_OUT)/overbench.db
PAPER_CHECKPOINTS ?= $(PAPER_OUT)
PAPER_GRID         = --algos $(CAMPAIGN_ALGOS) --seeds $(PAPER_SEEDS) --steps $(PAPER_STEPS) --workers $(PAPER_WORKERS) \
                     --db $(PAPER_DB) --out $(PAPER_OUT)

campaign-paper-estimate: $(STAMP)
	$(BENCH) run --suite pybullet $(PAPER_GRID) --estimate
	$(BENCH) run --suite mujoco $(PAPER_GRID) --estimate

campaign-paper: $(TEST_STAMP)
	@test -n "$(RAY_ADDRESS)" || (echo "campaign-paper needs RAY_ADDRESS=HOST:PORT (a Ray cluster; see README, Running on a cluster)"; exit 2)
	$(BENCH) run --suite pybullet $(PAPER_GRID) --executor ray --ray-address $(RAY_ADDRESS) \
		--checkpoint-dir $(PAPER_CHECKPOINTS) --no-leaderboard --no-progress
	$(BENCH) run --suite mujoco $(PAPER_GRID) --executor ray --ray-address $(RAY_ADDRESS) \
		--checkpoint-dir $(PAPER_CHECKPOINTS) --no-leaderboard --no-progress
	$(BENCH) plot --db $(PAPER_DB) --out $(PAPER_OUT)/plots
	$(BENCH) leaderboard --db $(PAPER_DB) --out $(PAPER_OUT)
	$(BENCH) findings --db $(PAPER_DB) --out $(PAPER_OUT)

clean-quickstart:
	rm -rf $(QUICK_OUT)
