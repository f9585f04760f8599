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

# The cluster tests need Ray and a PostgreSQL driver (extras ray, postgres), the TensorBoard tests the tensorboard
# extra; `make run` stays without them.
# torch is installed already (above), so pip keeps it. The PostgreSQL server (initdb, pg_ctl) is the system's.
$(TEST_STAMP): $(STAMP) pyproject.toml
	@echo "installing the test extras (ray, psycopg, tensorboard) ..."
	@$(PIP) install -e ".[dev,ray,postgres,tensorboard]" 2>&1 | grep -v "is ignored" || true
	@$(PY) -W ignore -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"
	@$(PY) -c "import ray, psycopg, tensorboard" 2>/dev/null || (echo "install of the test extras failed: see above"; exit 1)
	@touch $(TEST_STAMP)

# The suite runs on TEST_WORKERS processes (pytest-xdist): tests are spread one by one, except those of one
# xdist_group (the cluster tests share one Ray cluster and one PostgreSQL server), which stay on one worker.
TEST_WORKERS ?= 2
test: $(TEST_STAMP)
	@$(VENV)/bin/python -m pytest tests -n $(TEST_WORKERS) --dist loadgroup --durations=15

# The committed campaign (DESIGN §5; docs/how-to/reproduce-the-campaign.md): only these targets add runs to
# CAMPAIGN_OUT. 100,000 env steps per run, otherwise the paper's protocol (the presets' Spinning Up defaults):
# 10,000 random start steps, updates in blocks every 50 steps from step 1,000, 300-300 networks, batch 100,
# evaluations every 5,000 steps over 10 episodes with the overestimation instruments on; the four PyBullet tasks.
# Parts, in CAMPAIGN_PARTS order (each CAMPAIGN_ALGOS_<part> × the suite × CAMPAIGN_SEEDS_<part> seeds):
#   a  ddpg, mmddpg-8-avg, td3    10 seeds   the paper's core comparison
#   b  mddpg-5, sac                5 seeds   CAMPAIGN_SEEDS_b=10 extends it
#   c  mmddpg-8-min, steve, tqc    5 seeds   optional (CAMPAIGN_PARTS="a b c"), each learner at its own default
#                                            protocol; it starts only when parts a and b have nothing left to run
# A part runs in blocks of CAMPAIGN_BLOCK seeds (seeds 0-4 of every algorithm × task, then 5-9), one bench run a
# block, its estimate printed first; every block resumes (finished runs are skipped) and a failed run does not stop
# the others. While a block runs, its finished runs are packed every CAMPAIGN_COMMIT_EVERY seconds and at its end
# into append-only shards (bench db pack: CAMPAIGN_OUT/shards/, a file is never rewritten) and, with
# CAMPAIGN_COMMIT=1, committed: a machine that goes away loses that interval and the runs in flight, no more.
# `make campaign-estimate` prints every part's CPU-hours (bench run --estimate: calibrated from finished runs of the
# same algorithm × task at any budget, this campaign's and CAMPAIGN_CALIBRATION's, the 5,000-step campaign).
# Tables and figures: `make campaign-report`, rarely (its figures are ~11 MB of history each time they change).
CAMPAIGN_OUT          ?= results/campaign-100k
CAMPAIGN_SUITE        ?= pybullet
CAMPAIGN_STEPS        ?= 100000
CAMPAIGN_EVAL         ?= 5000
CAMPAIGN_EPISODES     ?= 10
CAMPAIGN_START        ?= 10000
CAMPAIGN_WORKERS      ?= 2
CAMPAIGN_BLOCK        ?= 5
CAMPAIGN_COMMIT       ?= 0
CAMPAIGN_COMMIT_EVERY ?= 900
CAMPAIGN_PARTS        ?= a b
CAMPAIGN_PROTOCOL     ?= start_steps=$(CAMPAIGN_START) update_after=1000 update_every=50 hidden=300,300 batch_size=100 \
                         eval_episodes=$(CAMPAIGN_EPISODES) instrument_every=1
CAMPAIGN_ALGOS_a      ?= ddpg,mmddpg-8-avg,td3
CAMPAIGN_SEEDS_a      ?= 10
CAMPAIGN_SET_a        ?= $(CAMPAIGN_PROTOCOL)
CAMPAIGN_ALGOS_b      ?= mddpg-5,sac
CAMPAIGN_SEEDS_b      ?= 5
CAMPAIGN_SET_b        ?= $(CAMPAIGN_PROTOCOL)
CAMPAIGN_ALGOS_c      ?= mmddpg-8-min,steve,tqc
CAMPAIGN_SEEDS_c      ?= 5
CAMPAIGN_SET_c        ?= eval_episodes=$(CAMPAIGN_EPISODES) instrument_every=1
CAMPAIGN_AFTER_c      ?= a b
# finished runs to calibrate the estimates from besides the campaign's own (the 5,000-step campaign's working
# copy, unpacked from its overbench.db.xz by campaign-db); empty: none
CAMPAIGN_CALIBRATION  ?= results/campaign/overbench.db
BENCH                 := $(VENV)/bin/bench
# git ignores the working copy overbench.db (what bench run resumes and the reports read); the shards are committed
CAMPAIGN_DB            = $(CAMPAIGN_OUT)/overbench.db
CAMPAIGN_SHARDS        = $(CAMPAIGN_OUT)/shards
CAMPAIGN_PATHS         = $(CAMPAIGN_SHARDS) $(CAMPAIGN_OUT)/CAMPAIGN
comma := ,
empty :=
space := $(empty) $(empty)
# $(call campaign_grid,PART): the bench run flags of a part, seeds aside
campaign_grid = --suite $(CAMPAIGN_SUITE) --algos $(CAMPAIGN_ALGOS_$(1)) --steps $(CAMPAIGN_STEPS) \
	--eval-every $(CAMPAIGN_EVAL) --workers $(CAMPAIGN_WORKERS) --out $(CAMPAIGN_OUT) --campaign \
	$(if $(strip $(CAMPAIGN_SET_$(1))),--set $(CAMPAIGN_SET_$(1)))
CAMPAIGN_CALIBRATE = $(if $(strip $(CAMPAIGN_CALIBRATION)),$$(test -f $(CAMPAIGN_CALIBRATION) && \
	echo --calibration-db sqlite:///$(CAMPAIGN_CALIBRATION)))

.PHONY: campaign-db campaign-estimate campaign-pack campaign-report campaign-paper campaign-paper-estimate \
        $(addprefix campaign-part-,a b c)
campaign-db: $(STAMP)
	@mkdir -p $(CAMPAIGN_OUT) && { test -f $(CAMPAIGN_OUT)/CAMPAIGN || printf '%s\n' \
		"This folder is overbench's committed campaign: only make campaign adds runs here (bench run --campaign);" \
		"its database is committed as append-only shards in shards/ (bench db pack); bench db unpack merges them" \
		"into overbench.db. docs/how-to/reproduce-the-campaign.md says how." > $(CAMPAIGN_OUT)/CAMPAIGN; }
	@test ! -d $(CAMPAIGN_SHARDS) || $(BENCH) db unpack --db sqlite:///$(CAMPAIGN_DB)
	@$(if $(strip $(CAMPAIGN_CALIBRATION)),test -f $(CAMPAIGN_CALIBRATION) || test ! -f $(CAMPAIGN_CALIBRATION).xz || \
		$(BENCH) db unpack --db sqlite:///$(CAMPAIGN_CALIBRATION),true)

# $(call campaign_save,WHAT): pack the finished runs no shard holds yet; with CAMPAIGN_COMMIT=1 commit the new shards
campaign_save = $(BENCH) db pack --db sqlite:///$(CAMPAIGN_DB) && if [ "$(CAMPAIGN_COMMIT)" = 1 ]; then \
	git add $(CAMPAIGN_PATHS) && { git diff --cached --quiet -- $(CAMPAIGN_PATHS) || git commit -q -m "campaign: $(1), \
	$$(git diff --cached --name-only --diff-filter=A -- $(CAMPAIGN_SHARDS) | wc -l | tr -d ' ') new shard(s) of finished \
	runs ($(CAMPAIGN_STEPS) steps, $$(date -u '+%Y-%m-%d %H:%M') UTC)" -- $(CAMPAIGN_PATHS); }; fi

# $(call campaign_part,PART): the part's estimate, then its seed blocks; each block's bench run beside a saver that
# packs (and commits) every CAMPAIGN_COMMIT_EVERY s, then once more at its end. The shell's status is 1 if a run
# failed (the others finished); bad input (2) or an interrupted bench (any other status) stops everything.
define campaign_part
echo "== campaign part $(1): $(CAMPAIGN_ALGOS_$(1)) on $(CAMPAIGN_SUITE), $(CAMPAIGN_SEEDS_$(1)) seeds"; \
go=1; $(foreach q,$(CAMPAIGN_AFTER_$(1)),$(BENCH) run $(call campaign_grid,$(q)) --seeds $(CAMPAIGN_SEEDS_$(q)) \
	--estimate | grep -q "estimate: nothing to run" || { echo "campaign: part $(1) waits for part $(q): it has runs left \
	(make campaign-estimate)"; go=0; };) \
if [ $$go = 1 ]; then \
$(BENCH) run $(call campaign_grid,$(1)) --seeds $(CAMPAIGN_SEEDS_$(1)) --estimate $(CAMPAIGN_CALIBRATE) || exit $$?; \
hi=0; while [ $$hi -lt $(CAMPAIGN_SEEDS_$(1)) ]; do hi=$$((hi + $(CAMPAIGN_BLOCK))); \
	[ $$hi -le $(CAMPAIGN_SEEDS_$(1)) ] || hi=$(CAMPAIGN_SEEDS_$(1)); \
	echo "== campaign part $(1), seeds 0-$$((hi - 1))"; stop=$$(mktemp -d); \
	( t=0; while [ ! -e $$stop/done ]; do sleep 5; t=$$((t + 5)); if [ $$t -ge $(CAMPAIGN_COMMIT_EVERY) ]; then \
		t=0; $(call campaign_save,part $(1) seeds 0-$$((hi - 1)) so far); fi; done ) & saver=$$!; \
	$(BENCH) run $(call campaign_grid,$(1)) --seeds $$hi --no-leaderboard --no-progress $(CAMPAIGN_CALIBRATE); \
	rc=$$?; touch $$stop/done; wait $$saver; rm -rf $$stop; \
	$(call campaign_save,part $(1) seeds 0-$$((hi - 1))) || status=1; \
	case $$rc in 0) ;; 1) status=1 ;; *) exit $$rc ;; esac; \
done; else status=1; fi;
endef

campaign: campaign-db
	@status=0; $(foreach p,$(CAMPAIGN_PARTS),$(call campaign_part,$(p))) exit $$status

$(addprefix campaign-part-,a b c): campaign-part-%: campaign-db
	@status=0; $(call campaign_part,$*) exit $$status

campaign-estimate: campaign-db
	@$(foreach p,a b c,echo "== campaign part $(p): $(CAMPAIGN_ALGOS_$(p)) on $(CAMPAIGN_SUITE), $(CAMPAIGN_SEEDS_$(p)) seeds"; \
		$(BENCH) run $(call campaign_grid,$(p)) --seeds $(CAMPAIGN_SEEDS_$(p)) --estimate $(CAMPAIGN_CALIBRATE) || exit $$?;)

# pack (and with CAMPAIGN_COMMIT=1 commit) what has finished, e.g. before a machine goes away mid-block
campaign-pack: $(STAMP)
	@$(call campaign_save,runs finished so far)

# Tables, figures and findings from the database alone (no run). (No $(MAKE) in a recipe line above: `make -n` runs
# such lines, and these commit.)
# the plan the report counts runs against: every algorithm of CAMPAIGN_PARTS at its part's seeds (ddpg=10,...)
CAMPAIGN_REPORT_ALGOS = $(subst $(space),$(comma),$(foreach p,$(CAMPAIGN_PARTS),$(CAMPAIGN_ALGOS_$(p))))
CAMPAIGN_REPORT_SEEDS = $(subst $(space),$(comma),$(foreach p,$(CAMPAIGN_PARTS),$(foreach a,$(subst \
                        $(comma),$(space),$(CAMPAIGN_ALGOS_$(p))),$(a)=$(CAMPAIGN_SEEDS_$(p)))))
CAMPAIGN_REPORT = $(BENCH) plot --out $(CAMPAIGN_OUT)/plots && $(BENCH) leaderboard --out $(CAMPAIGN_OUT) && \
                  $(BENCH) findings --out $(CAMPAIGN_OUT) --readme results/README.md --plan-suites $(CAMPAIGN_SUITE) \
                  --plan-algos $(CAMPAIGN_REPORT_ALGOS) --plan-seeds $(CAMPAIGN_REPORT_SEEDS)
campaign-report: campaign-db
	$(CAMPAIGN_REPORT)

# The paper's protocol (1e6 steps, 10 seeds, evaluations every 5k with 10 episodes: the config defaults) on a
# Ray cluster: make campaign-paper RAY_ADDRESS=HEAD:6379 PAPER_DB=postgresql://… PAPER_CHECKPOINTS=/shared/…
# PAPER_WORKERS is the cluster's CPU count (for the wall-time estimate printed before the grid starts).
PAPER_OUT         ?= results/campaign-paper
PAPER_ALGOS       ?= all
PAPER_STEPS       ?= 1000000
PAPER_SEEDS       ?= 10
PAPER_WORKERS     ?= 64
PAPER_DB          ?= sqlite:///$(PAPER_OUT)/overbench.db
PAPER_CHECKPOINTS ?= $(PAPER_OUT)
PAPER_GRID         = --algos $(PAPER_ALGOS) --seeds $(PAPER_SEEDS) --steps $(PAPER_STEPS) --workers $(PAPER_WORKERS) \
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
