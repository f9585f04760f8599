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

QUICK_RUN    = $(VENV)/bin/bench run --suite pybullet --algos $(QUICK_ALGOS) --seeds 1 --steps $(QUICK_STEPS) \
		--eval-every 2500 --out $(QUICK_OUT) \
		--set start_steps=1000 update_after=1000 eval_episodes=3

run: $(STAMP)
	@$(QUICK_RUN)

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

# The committed campaign (results/campaign/, DESIGN §5): only these targets add runs there. The budget is the
# variables below: the same steps and settings for every algorithm, CAMPAIGN_SEEDS >= 5, all four tasks of each
# suite. It runs in parts, one per algorithm group × suite, in CAMPAIGN_GROUPS order (the paper's core comparison
# first, REDQ last: at 20 updates per step it costs ~20x DDPG's time and ~60x its FLOPs per env step, as measured). Every part resumes (the run DB keeps
# each finished run; re-running skips them), a failed run does not stop the others, and CAMPAIGN_COMMIT=1
# regenerates the tables/figures/findings and commits results/ after each part.
# `make campaign-estimate` prints the CPU-hours and wall time of every part (bench run --estimate) first.
CAMPAIGN_OUT      ?= results/campaign
CAMPAIGN_STEPS    ?= 5000
CAMPAIGN_SEEDS    ?= 5
CAMPAIGN_EVAL     ?= 1000
CAMPAIGN_WORKERS  ?= 2
CAMPAIGN_SET      ?= start_steps=1000 eval_episodes=3
CAMPAIGN_COMMIT   ?= 0
CAMPAIGN_SUITES   ?= pybullet mujoco
# group:algorithms, in the order they run (together: the `all` set of `bench list`)
CAMPAIGN_GROUPS   ?= core:ddpg,mmddpg-8-avg,td3,sac multistep:mddpg-3,mddpg-5,mmddpg-8-min,mmddpg-8-avg1 \
                     model:mve,steve tqc:tqc redq:redq
comma := ,
empty :=
space := $(empty) $(empty)
# every algorithm of the groups (what the README's plan counts)
CAMPAIGN_ALGOS    ?= $(subst $(space),$(comma),$(foreach p,$(CAMPAIGN_GROUPS),$(word 2,$(subst :, ,$(p)))))
CAMPAIGN_GRID      = --seeds $(CAMPAIGN_SEEDS) --steps $(CAMPAIGN_STEPS) --eval-every $(CAMPAIGN_EVAL) \
                     --workers $(CAMPAIGN_WORKERS) --out $(CAMPAIGN_OUT) --campaign --set $(CAMPAIGN_SET)
BENCH             := $(VENV)/bin/bench
CAMPAIGN_PATHS     = $(CAMPAIGN_OUT) results/README.md
# The run DB is committed packed (overbench.db.xz, ~9x smaller; bench db pack/unpack); git ignores overbench.db,
# the working copy every target below reads and resumes. campaign-db brings it up to the packed copy (a fresh
# clone; a pull of new parts): `bench db unpack` replaces it only when that loses no run, else leaves it or stops.
CAMPAIGN_DB        = $(CAMPAIGN_OUT)/overbench.db

.PHONY: campaign-db campaign-estimate campaign-pybullet campaign-mujoco campaign-report campaign-paper campaign-paper-estimate
campaign-db: $(STAMP)
	@test ! -f $(CAMPAIGN_DB).xz || $(BENCH) db unpack --db sqlite:///$(CAMPAIGN_DB)

campaign: campaign-db
	@$(call campaign_parts,$(CAMPAIGN_SUITES),$(CAMPAIGN_REPORT) || status=1;)

campaign-estimate: campaign-db
	@for part in $(CAMPAIGN_GROUPS); do group=$${part%%:*}; algos=$${part\#*:}; for suite in $(CAMPAIGN_SUITES); do \
		echo "== campaign part: $$group on $$suite ($$algos)"; \
		$(BENCH) run --suite $$suite --algos $$algos $(CAMPAIGN_GRID) --estimate || exit $$?; done; done

campaign-pybullet campaign-mujoco: campaign-%: campaign-db
	@$(call campaign_parts,$*,)

# $(call campaign_parts,SUITES,LAST): every group on every suite (group-major), each part committed when
# CAMPAIGN_COMMIT=1, then the commands LAST. A part whose bench run exits 1 (a run failed or diverged; the
# others finished) does not stop the next; bad input (2) or an interrupted bench (any other status) stops
# everything with that status. The exit status is 1 if any part or report failed.
campaign_parts = status=0; for part in $(CAMPAIGN_GROUPS); do group=$${part%%:*}; algos=$${part\#*:}; \
	for suite in $(1); do echo "== campaign part: $$group on $$suite ($$algos)"; \
		$(BENCH) run --suite $$suite --algos $$algos $(CAMPAIGN_GRID) --no-leaderboard --no-progress; \
		rc=$$?; case $$rc in 0) ;; 1) status=1 ;; *) exit $$rc ;; esac; \
		if [ "$(CAMPAIGN_COMMIT)" = 1 ]; then \
			if $(CAMPAIGN_REPORT); then git add $(CAMPAIGN_PATHS) && { git diff --cached --quiet -- $(CAMPAIGN_PATHS) || \
				git commit -q -m "campaign: $$group on $$suite ($(CAMPAIGN_STEPS) steps, $(CAMPAIGN_SEEDS) seeds)" \
				-- $(CAMPAIGN_PATHS); } || status=1; \
			else echo "campaign: the report after $$group on $$suite failed (see above)"; status=1; fi; fi; \
	done; done; $(2) exit $$status

# Tables, figures and findings from the database alone (no run), and the packed DB: regenerate them after any part.
# (No $(MAKE) in a recipe line above: `make -n` runs such lines, and that one commits.)
CAMPAIGN_REPORT = $(BENCH) plot --out $(CAMPAIGN_OUT)/plots && $(BENCH) leaderboard --out $(CAMPAIGN_OUT) && \
                  $(BENCH) findings --out $(CAMPAIGN_OUT) --readme results/README.md \
                  --plan-suites $(subst $(space),$(comma),$(strip $(CAMPAIGN_SUITES))) --plan-algos $(CAMPAIGN_ALGOS) \
                  --plan-seeds $(CAMPAIGN_SEEDS) && $(BENCH) db pack --db sqlite:///$(CAMPAIGN_DB)
campaign-report: campaign-db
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

# The documentation (docs/, mkdocs.yml). `make docs` builds the site into build/site/, warnings as errors (a broken
# link or reference fails it). `make docs-generate` rewrites the generated reference pages (CLI, config fields,
# algorithms, suites) and the blocks that quote committed results files (python -m bench.cli.docs; a test fails
# while they are stale). `make docs-transcript` captures what `make run` prints into results/make-run.txt (the
# README quotes it), then regenerates. `make test` installs the docs extra and Debian's chromium (the browser test).
DOCS_STAMP := $(VENV)/.overbench-docs-extras
.PHONY: docs docs-generate docs-transcript chromium
$(DOCS_STAMP): $(STAMP) pyproject.toml
	@echo "installing the docs extra (mkdocs-material, mkdocstrings) ..."
	@$(PIP) install -e ".[docs]" 2>&1 | grep -v "is ignored" || true
	@$(PY) -W ignore -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"
	@$(PY) -c "import mkdocs, material, mkdocstrings, websockets" 2>/dev/null \
		|| (echo "install of the docs extra failed: see above"; exit 1)
	@touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	@NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

docs-generate: $(STAMP)
	@$(PY) -m bench.cli.docs

docs-transcript: $(STAMP)
	@$(QUICK_RUN) > results/make-run.txt 2>&1 || { cat results/make-run.txt; exit 1; }
	@cat results/make-run.txt
	@$(PY) -m bench.cli.docs

# Debian's chromium for tests/test_docs_site.py, installed when missing (as root, with apt-get); elsewhere that test
# is skipped with the reason.
chromium:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian's chromium (the documentation's browser test) ..."; \
		{ DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium fonts-dejavu-core \
			>/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive \
			apt-get install -y -qq --no-install-recommends chromium fonts-dejavu-core >/dev/null 2>&1; }; } \
		|| echo "chromium could not be installed: the documentation's browser test will be skipped"; \
	else echo "no chromium, and no root apt-get to install it: the documentation's browser test will be skipped"; fi

test: $(DOCS_STAMP) chromium

# the campaign's report also regenerates the README's results teaser and the numbers the docs quote
CAMPAIGN_REPORT += && $(PY) -m bench.cli.docs
