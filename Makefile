# biped_codegen — every target sets up what it needs (a fresh clone works).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup codegen test bench lint clean sim figures push-sweep family montecarlo plants \
        neighbourhood departures budget gait load-share cancel-from-start observer-gain \
        noise-limit touchdown-share unload-pull push-recovery kalman kalman-read \
        stop-rest rear-hold torso-upright friction-held

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

codegen: setup
	$(PY) -m codegen

test: codegen
	$(PY) -m pytest -q

bench: codegen
	$(PY) -m biped_codegen.bench

# The main job: the nominal walk, its figures and animation in results/nominal/.
sim: codegen
	$(VENV)/bin/biped simulate --scenario nominal --out results/nominal

# The paper's Figs. 4-12 (each from its scenario's run) and the runs, in results/paper/.
figures: codegen
	$(VENV)/bin/biped figures --out results/paper

# The push-recovery map: push sizes x push times over one gait cycle, in results/push-sweep/.
push-sweep: codegen
	$(VENV)/bin/biped push-sweep --out results/push-sweep

# The acceptance lines over a family of 16 runs (nominal, 12 case-1 versions, 3 pushes), in
# results/family/. Other settings (dotted scenario keys):
#   .venv/bin/biped family --set controller.departures.w_torso_angle=1000 --out DIR
family: codegen
	$(VENV)/bin/biped family --out results/family

# Survival and at-rest rates (95 % Wilson intervals) over 100 random draws around case 1, for
# case 1, the push and the noise, in results/montecarlo/<base>/; then the same bases on the
# ground a real floor gives (issue 14's table): the hybrid plant with strict contact, n = 200,
# in results/montecarlo/strict-<base>/, and MuJoCo, n = 50, in results/montecarlo/mujoco-<base>/;
# last, `nominal-capture` (the walk on the strict ground) with the plant's links scaled by
# 0.9-1.1 (docs/ranges/model-error.toml), n = 100, in results/montecarlo/capture-model-error/,
# and the same for `nominal-sensed` (the feet's force sensors read) in .../sensed-model-error/,
# and with the observer on, reading the rear foot's force (observer.forces), in
# .../sensed-observer-model-error/; then case 1, the push and the noise with `nominal-sensed`'s
# settings and that observer on strict, n = 200, in results/montecarlo/sensed-<base>/; last,
# the push alone and the noise alone on the nominal robot with `nominal-sensed`'s settings (no
# observer), n = 100, in results/montecarlo/sensed-push-alone/ and .../sensed-noise-alone/,
# and the push alone again with the torso's inertia that of a uniform rod (1.0 kg m^2 about
# its CoM instead of Table 1's 18.99; a diagnostic of what limits the push) in
# .../sensed-push-alone-rod-torso/; and `nominal-capture` with the model error on MuJoCo
# (its hybrid-only plant settings reset, the `ideal` check), n = 50, in
# results/montecarlo/mujoco-capture-model-error/.
# On a cluster: SCHEDULER=tcp://...
MC_N    ?= 100
MC_SEED ?= 1
MC_STRICT_N ?= 200
MC_MUJOCO_N ?= 50
MC_NB_N ?= 30
MC_BASES = slow-disturbance push noise
# case 1's disturbances (scenarios._CASE1), for the bases run with `nominal-sensed`'s settings
CASE1 = {type="ParameterMismatch",mass_scale=1.5,inertia_scale=1.5,com_scale=1.5},{type="JointFriction",k1=50.0,k2=6.0},{type="ConstantTorque",torque=30.0}
# The same read as printed (slow-disturbance-generalized): friction and torque on every theta_i.
CASE1_GEN = {type="ParameterMismatch",mass_scale=1.5,inertia_scale=1.5,com_scale=1.5},{type="JointFriction",k1=50.0,k2=6.0,space="generalized"},{type="ConstantTorque",torque=30.0,space="generalized"}
MC     = $(VENV)/bin/biped montecarlo --seed $(MC_SEED) \
         $(if $(SCHEDULER),--scheduler $(SCHEDULER))
montecarlo: codegen
	$(MC) --n $(MC_N) --base slow-disturbance --out results/montecarlo/slow-disturbance
	$(MC) --n $(MC_N) --base push --paired --out results/montecarlo/push
	$(MC) --n $(MC_N) --base noise --out results/montecarlo/noise
	for b in $(MC_BASES); do \
	  $(MC) --n $(MC_STRICT_N) --base $$b --set 'plant.contact_check="strict"' \
	    --out results/montecarlo/strict-$$b || exit 1; \
	  $(MC) --n $(MC_MUJOCO_N) --base $$b --set 'plant.engine="mujoco"' \
	    --out results/montecarlo/mujoco-$$b || exit 1; \
	done
	$(MC) --n $(MC_N) --base nominal-capture --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --out results/montecarlo/capture-model-error
	$(MC) --n $(MC_N) --base nominal-sensed --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --out results/montecarlo/sensed-model-error
	$(MC) --n $(MC_N) --base nominal-sensed --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --set observer.c=1000 --set observer.forces=true \
	  --out results/montecarlo/sensed-observer-model-error
	$(MC) --n $(MC_STRICT_N) --base nominal-sensed --set 'disturbances=[$(CASE1)]' \
	  --set observer.c=1000 --set observer.forces=true \
	  --out results/montecarlo/sensed-slow-disturbance
	$(MC) --n $(MC_STRICT_N) --base nominal-sensed --set observer.c=1000 \
	  --set observer.forces=true \
	  --set 'disturbances=[$(CASE1),{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out results/montecarlo/sensed-push
	$(MC) --n $(MC_STRICT_N) --base nominal-sensed --set observer.c=1000 --set seed=1 \
	  --set observer.forces=true \
	  --set 'disturbances=[$(CASE1),{type="MeasurementNoise",theta3_var=0.01,dtheta3_var=0.1}]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' \
	  --out results/montecarlo/sensed-noise
	$(MC) --n $(MC_N) --base nominal-sensed \
	  --set 'disturbances=[{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out results/montecarlo/sensed-push-alone
	$(MC) --n $(MC_N) --base nominal-sensed \
	  --set 'disturbances=[{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --set 'params.inertia=[0.69,1.31,1.0,1.31,0.69]' \
	  --out results/montecarlo/sensed-push-alone-rod-torso
	$(MC) --n $(MC_N) --base nominal-sensed --set seed=1 \
	  --set 'disturbances=[{type="MeasurementNoise",theta3_var=0.01,dtheta3_var=0.1}]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' \
	  --out results/montecarlo/sensed-noise-alone
	$(MC) --n $(MC_MUJOCO_N) --base nominal-capture --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --set 'plant.engine="mujoco"' --set 'plant.contact_check="ideal"' \
	  --set 'plant.impact="pinned"' --set plant.event_samples=false \
	  --out results/montecarlo/mujoco-capture-model-error

# The double support's load shared (controller.contact.dsp_load_share, session 15) as rates,
# n = 100, around `nominal-sensed` with the observer reading the rear foot's force: the 1.5x
# links drawn (each scale in 1.3-1.7) with the defaults, the share, the hip band 0.70-0.72 m
# with stop_offset 0, and both; case 1 drawn with the band and stop_offset 0, without and with
# the share; the nominal robot under the +-10 % model error with the share. In
# results/load-share/<row>/.
LS_OBS  = --base nominal-sensed --set observer.c=1000 --set observer.forces=true
LS_LINKS = --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.5,inertia_scale=1.5,com_scale=1.5}]'
LS_BAND = --set controller.contact.stop_offset=0.0 --set 'controller.departures.hip_band=[0.70,0.72]'
LS_ON   = --set controller.contact.dsp_load_share=true
load-share: codegen
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_LINKS) --out results/load-share/links
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_LINKS) $(LS_ON) --out results/load-share/links-share
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_LINKS) $(LS_BAND) --out results/load-share/links-band
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_LINKS) $(LS_BAND) $(LS_ON) \
	  --out results/load-share/links-band-share
	$(MC) --n $(MC_N) $(LS_OBS) --set 'disturbances=[$(CASE1)]' $(LS_BAND) \
	  --out results/load-share/case1-band
	$(MC) --n $(MC_N) $(LS_OBS) --set 'disturbances=[$(CASE1)]' $(LS_BAND) $(LS_ON) \
	  --out results/load-share/case1-band-share
	$(MC) --n $(MC_N) $(LS_OBS) --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  $(LS_ON) --out results/load-share/model-error-share

# The inner loop's cancellation from the control step on (controller.estimate.cancel_from_start,
# sessions 16-17) with the double support's load shared, around `nominal-sensed` with the
# observer reading the rear foot's force, strict: case 1, its push (paired) and its noise
# drawn, n = 200 (issue 14's table); the nominal robot under the +-10 % model error and the
# 1.5x links alone, n = 100; case 1 and the model error without the share, n = 100; and two
# settings beside them (session 18): case 1 with the unload ramp's floor
# (contact.unload_band 30 N), n = 200, and its push with the observer holding the push as
# an impact (observer.impulse_rate 0.3 rad/s), paired, n = 100; the model error with
# contact.normal_margin 30, 40 and 50 N and case 1 with 40 N, n = 100; the model error and
# case 1 with contact.change_margin 0.1, 0.2 and 0.3, n = 100; and with two passes of the
# series in DSP (solver.dsp_passes 2): case 1 (n = 200), its push (paired) and its noise, the
# model error and the links (n = 100), and case 1 with three passes (n = 100; session 19). In
# results/cancel-from-start/<row>/.
CFS_ON = --set controller.estimate.cancel_from_start=true
P2_ON  = --set controller.solver.dsp_passes=2
cancel-from-start: codegen
	$(MC) --n $(MC_STRICT_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set 'disturbances=[$(CASE1)]' \
	  --out results/cancel-from-start/case1
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --out results/cancel-from-start/model-error
	$(MC) --n $(MC_STRICT_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --paired \
	  --set 'disturbances=[$(CASE1),{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out results/cancel-from-start/push
	$(MC) --n $(MC_STRICT_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set seed=1 \
	  --set 'disturbances=[$(CASE1),{type="MeasurementNoise",theta3_var=0.01,dtheta3_var=0.1}]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' \
	  --out results/cancel-from-start/noise
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) $(LS_LINKS) --out results/cancel-from-start/links
	$(MC) --n $(MC_N) $(LS_OBS) $(CFS_ON) --set 'disturbances=[$(CASE1)]' \
	  --out results/cancel-from-start/case1-no-share
	$(MC) --n $(MC_N) $(LS_OBS) $(CFS_ON) --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --out results/cancel-from-start/model-error-no-share
	$(MC) --n $(MC_STRICT_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set controller.contact.unload_band=30 \
	  --set 'disturbances=[$(CASE1)]' --out results/cancel-from-start/case1-unload-band
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set observer.impulse_rate=0.3 --paired \
	  --set 'disturbances=[$(CASE1),{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out results/cancel-from-start/push-impulse
	for m in 30 40 50; do \
	  $(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set controller.contact.normal_margin=$$m \
	    --config docs/ranges/model-error.toml \
	    --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	    --out results/cancel-from-start/model-error-margin$$m || exit 1; \
	done
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set controller.contact.normal_margin=40 \
	  --set 'disturbances=[$(CASE1)]' --out results/cancel-from-start/case1-margin40
	for k in 0.1 0.2 0.3; do \
	  $(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set controller.contact.change_margin=$$k \
	    --config docs/ranges/model-error.toml \
	    --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	    --out results/cancel-from-start/model-error-change$$k || exit 1; \
	  $(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set controller.contact.change_margin=$$k \
	    --set 'disturbances=[$(CASE1)]' --out results/cancel-from-start/case1-change$$k || exit 1; \
	done
	$(MC) --n $(MC_STRICT_N) $(LS_OBS) $(LS_ON) $(CFS_ON) $(P2_ON) --set 'disturbances=[$(CASE1)]' \
	  --out results/cancel-from-start/case1-passes2
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) --set controller.solver.dsp_passes=3 \
	  --set 'disturbances=[$(CASE1)]' --out results/cancel-from-start/case1-passes3
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) $(P2_ON) --config docs/ranges/model-error.toml \
	  --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]' \
	  --out results/cancel-from-start/model-error-passes2
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) $(P2_ON) $(LS_LINKS) \
	  --out results/cancel-from-start/links-passes2
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) $(P2_ON) --paired \
	  --set 'disturbances=[$(CASE1),{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out results/cancel-from-start/push-passes2
	$(MC) --n $(MC_N) $(LS_OBS) $(LS_ON) $(CFS_ON) $(P2_ON) --set seed=1 \
	  --set 'disturbances=[$(CASE1),{type="MeasurementNoise",theta3_var=0.01,dtheta3_var=0.1}]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' \
	  --out results/cancel-from-start/noise-passes2

# The observer's gain with two passes of the series in DSP (session 20): `make
# cancel-from-start`'s settings (nominal-sensed, the observer reading the rear foot's force,
# the load shared, the cancellation from the control step on, strict) with
# solver.dsp_passes 2, seed 1, n = 100 unless said. Case 1 at observer c 1500, 2000, 3000
# and 4000 (c 1000 is cancel-from-start's case1-passes2), and at c 2000 with one pass; case 1
# with contact.stop_offset 0, 0.02 and 0.04 m at c 1000 and 0.02, 0.04 and 0.06 m at c 2000,
# 0.06 m at c 2000 over 200 draws and at c 3000; at c 2000 with contact.unload_band 30 N, and
# with stop_offset 0.04 m, unload_band 10 N and unload_rate 1000 N/s; the nominal robot's
# +-10 % model error at c 2000 (stop_offset 0.08 and 0.06 m); case 1's push (paired) and its
# noise at c 2000; at c 2000 and stop_offset 0.06 m, the 1.5x links alone and case 1 with
# contact.capture_offset -10 % and +10 % (0.0495, 0.0605 m), and with contact.change_margin
# 0.1 and 0.2 (0.1 also over 200 draws). In results/observer-gain/<row>/.
OG_ON   = $(LS_OBS) $(LS_ON) $(CFS_ON) $(P2_ON)
OG_MC   = $(MC) $(OG_ON) --set 'disturbances=[$(CASE1)]'
OG_OME  = --config docs/ranges/model-error.toml \
          --set 'disturbances=[{type="ParameterMismatch",mass_scale=1.0,inertia_scale=1.0,com_scale=1.0}]'
observer-gain: codegen
	for c in 1500 2000 3000 4000; do \
	  $(OG_MC) --n $(MC_N) --set observer.c=$$c --out results/observer-gain/case1-c$$c || exit 1; \
	done
	$(OG_MC) --n $(MC_N) --set observer.c=2000 --set controller.solver.dsp_passes=1 \
	  --out results/observer-gain/case1-c2000-passes1
	for s in 0.0 0.02 0.04; do \
	  $(OG_MC) --n $(MC_N) --set controller.contact.stop_offset=$$s \
	    --out results/observer-gain/case1-c1000-stop$$s || exit 1; \
	done
	for s in 0.02 0.04 0.06; do \
	  $(OG_MC) --n $(MC_N) --set observer.c=2000 --set controller.contact.stop_offset=$$s \
	    --out results/observer-gain/case1-c2000-stop$$s || exit 1; \
	done
	$(OG_MC) --n $(MC_STRICT_N) --set observer.c=2000 --set controller.contact.stop_offset=0.06 \
	  --out results/observer-gain/case1-c2000-stop0.06-n200
	$(OG_MC) --n $(MC_N) --set observer.c=3000 --set controller.contact.stop_offset=0.06 \
	  --out results/observer-gain/case1-c3000-stop0.06
	$(OG_MC) --n $(MC_N) --set observer.c=2000 --set controller.contact.unload_band=30 \
	  --out results/observer-gain/case1-c2000-band30
	$(OG_MC) --n $(MC_N) --set observer.c=2000 --set controller.contact.stop_offset=0.04 \
	  --set controller.contact.unload_band=10 --set controller.contact.unload_rate=1000 \
	  --out results/observer-gain/case1-c2000-stop0.04-band10-rate1000
	$(MC) --n $(MC_N) $(OG_ON) $(OG_OME) --set observer.c=2000 \
	  --out results/observer-gain/model-error-c2000
	$(MC) --n $(MC_N) $(OG_ON) $(OG_OME) --set observer.c=2000 \
	  --set controller.contact.stop_offset=0.06 --out results/observer-gain/model-error-c2000-stop0.06
	$(MC) --n $(MC_N) $(OG_ON) --set observer.c=2000 --paired \
	  --set 'disturbances=[$(CASE1),{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out results/observer-gain/push-c2000
	$(MC) --n $(MC_N) $(OG_ON) --set observer.c=2000 --set seed=1 \
	  --set 'disturbances=[$(CASE1),{type="MeasurementNoise",theta3_var=0.01,dtheta3_var=0.1}]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' \
	  --out results/observer-gain/noise-c2000
	$(MC) --n $(MC_N) $(OG_ON) $(LS_LINKS) --set observer.c=2000 \
	  --set controller.contact.stop_offset=0.06 --out results/observer-gain/links-c2000-stop0.06
	for o in 0.0495 0.0605; do \
	  $(OG_MC) --n $(MC_N) --set observer.c=2000 --set controller.contact.stop_offset=0.06 \
	    --set controller.contact.capture_offset=$$o \
	    --out results/observer-gain/case1-c2000-stop0.06-capture$$o || exit 1; \
	done
	for k in 0.1 0.2; do \
	  $(OG_MC) --n $(MC_N) --set observer.c=2000 --set controller.contact.stop_offset=0.06 \
	    --set controller.contact.change_margin=$$k \
	    --out results/observer-gain/case1-c2000-stop0.06-change$$k || exit 1; \
	done
	$(OG_MC) --n $(MC_STRICT_N) --set observer.c=2000 --set controller.contact.stop_offset=0.06 \
	  --set controller.contact.change_margin=0.1 \
	  --out results/observer-gain/case1-c2000-stop0.06-change0.1-n200

# Where the noise enters (issue 14, session 21): at observer-gain's settings with observer c
# 2000, contact.stop_offset 0.06 m and contact.change_margin 0.1, seed 1, n = 100: case 1's
# noise at the paper's variances and with its standard deviations x 0.5 and x 0.25, each with
# the noise scenario's torso filter (0.05, 0.01) s; and case 1 with that filter and with
# (0.05, 0.005) s, no noise. In results/noise-limit/<row>/.
NL_MC    = $(MC) $(OG_ON) --set observer.c=2000 --set controller.contact.stop_offset=0.06 \
           --set controller.contact.change_margin=0.1 --set seed=1
NL_NOISE = {type="MeasurementNoise",theta3_var=$(1),dtheta3_var=$(2)}
noise-limit: codegen
	$(NL_MC) --n $(MC_N) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.1)]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' --out results/noise-limit/noise
	$(NL_MC) --n $(MC_N) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.0025,0.025)]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' --out results/noise-limit/noise-x0.5
	$(NL_MC) --n $(MC_N) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.000625,0.00625)]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' --out results/noise-limit/noise-x0.25
	for f in 0.01 0.005; do \
	  $(NL_MC) --n $(MC_N) --set 'disturbances=[$(CASE1)]' \
	    --set "controller.estimate.measurement_filter=[0.05,$$f]" \
	    --out results/noise-limit/filter-$$f-no-noise || exit 1; \
	done

# $(call PUSH_ROW,MC,OUT): case 1's push (paired, n = MC_N) by the Monte-Carlo command MC.
PUSH_ROW = $(1) --n $(MC_N) --paired \
	  --set 'disturbances=[$(CASE1),{type="Push",t=2.0,dtheta3_deg=5.0,ddtheta3=1.0}]' \
	  --out $(2)

# $(call CASE1_ROWS,MC,DIR): the n = MC_N rows by MC: the nominal robot's +-10 % model error,
# the 1.5x links alone, case 1's push (paired) and its noise, into DIR/<row>/.
CASE1_ROWS = $(1) --n $(MC_N) $(OG_OME) --out $(2)/model-error && \
	$(1) --n $(MC_N) $(LS_LINKS) --out $(2)/links && \
	$(call PUSH_ROW,$(1),$(2)/push) && \
	$(1) --n $(MC_N) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.1)]' \
	  --set 'controller.estimate.measurement_filter=[0.05,0.01]' --out $(2)/noise

# $(call CASE1_SWEEP,MC,KEY,VALUES,OUT): case 1's draws (n = MC_STRICT_N) by the Monte-Carlo
# command MC at each value of the setting KEY, one at a time, into OUT<value>/.
CASE1_SWEEP = for v in $(3); do \
	  $(1) --n $(MC_STRICT_N) --set 'disturbances=[$(CASE1)]' --set $(2)=$$v --out $(4)$$v \
	    || exit 1; \
	done

# Touchdowns into double support start from the shared statics (controller.contact.
# touchdown_share, session 21), at noise-limit's settings, seed 1: case 1 (n = 200) with
# change_margin 0.1 and 0; the nominal robot's +-10 % model error, the 1.5x links alone, case
# 1's push (paired) and its noise (n = 100); case 1 at observer c 1800 and 2200 and at
# change_margin 0.09 and 0.11 (n = 200). In results/touchdown-share/<row>/.
TS_MC = $(NL_MC) --set controller.contact.touchdown_share=true
touchdown-share: codegen
	$(TS_MC) --n $(MC_STRICT_N) --set 'disturbances=[$(CASE1)]' --out results/touchdown-share/case1
	$(TS_MC) --n $(MC_STRICT_N) --set 'disturbances=[$(CASE1)]' \
	  --set controller.contact.change_margin=0 --out results/touchdown-share/case1-change0
	$(call CASE1_ROWS,$(TS_MC),results/touchdown-share)
	$(call CASE1_SWEEP,$(TS_MC),observer.c,1800 2200,results/touchdown-share/case1-c)
	$(call CASE1_SWEEP,$(TS_MC),controller.contact.change_margin,0.09 0.11,results/touchdown-share/case1-change)

# Every named scenario on the hybrid plant (ideal and strict contact) and on MuJoCo, in
# results/plants/ (plants.json, plants.md: the README's table).
plants: codegen
	$(VENV)/bin/biped plants --out results/plants

# Each tuned setting of the default controller at -10 % and +10 %, one at a time, on nominal,
# slow-disturbance, push and noise (and the defaults once): which acceptance lines hold, in
# results/neighbourhood/ (neighbourhood.json, neighbourhood.md). On a cluster: SCHEDULER=tcp://...
neighbourhood: codegen
	$(VENV)/bin/biped neighbourhood $(if $(SCHEDULER),--scheduler $(SCHEDULER)) \
	    --out results/neighbourhood

# What each departure from the paper buys: survival and at-rest rates (95 % Wilson) of
# slow-disturbance and push over DEP_N draws, the defaults and each departure at its paper
# value on the same draws, in results/departures/ (departures.json, departures.md).
DEP_N    ?= 30
DEP_SEED ?= 1
departures: codegen
	$(VENV)/bin/biped departures --n $(DEP_N) --seed $(DEP_SEED) \
	    $(if $(SCHEDULER),--scheduler $(SCHEDULER)) --out results/departures

# The static torque budget of single support (biped budget): the least largest knee or hip
# torque gravity needs at the best pose, for the nominal robot and case 1's, over Table 2's hip
# band and over the strict gait's own (0.688-0.700 m), in results/budget*/budget.json.
budget: codegen
	$(VENV)/bin/biped budget --out results/budget
	$(VENV)/bin/biped budget --hip-band 0.688 0.700 --out results/budget-gait

# Does a walk exist within Table 2's limits on a ground that only pushes? Periodic steps for
# the nominal robot and case 1's (CasADi/IPOPT, each replayed open loop on the strict plant),
# in results/gait/gait.json.
gait: codegen
	$(VENV)/bin/biped gait --out results/gait

lint: setup
	$(VENV)/bin/ruff check .

clean:
	$(PY) -m codegen --clean

# The rear foot unloaded through zero (controller.contact.unload_target -20 N: a pull, which
# lifts the foot as the torques apply, session 22), at touchdown-share's settings, seed 1:
# case 1 (n = 200) at -20, -10 and -30 N; the nominal robot's +-10 % model error, the 1.5x
# links alone, case 1's push (paired) and its noise (n = 100); case 1 at the other tuned
# settings' +-10 %: observer c 1800 / 2200, change_margin 0.09 / 0.11, stop_offset 0.054 /
# 0.066 m (n = 200); case 1 read as printed, slow-disturbance-generalized (n = 100); case 1
# on MuJoCo (n = 50). In results/unload-pull/<row>/.
UP_MC = $(TS_MC) --set controller.contact.unload_target=-20
unload-pull: codegen
	$(UP_MC) --n $(MC_STRICT_N) --set 'disturbances=[$(CASE1)]' --out results/unload-pull/case1
	$(call CASE1_SWEEP,$(UP_MC),controller.contact.unload_target,-10 -30,results/unload-pull/case1-target)
	$(call CASE1_ROWS,$(UP_MC),results/unload-pull)
	$(call CASE1_SWEEP,$(UP_MC),observer.c,1800 2200,results/unload-pull/case1-c)
	$(call CASE1_SWEEP,$(UP_MC),controller.contact.change_margin,0.09 0.11,results/unload-pull/case1-change)
	$(call CASE1_SWEEP,$(UP_MC),controller.contact.stop_offset,0.054 0.066,results/unload-pull/case1-stop)
	$(UP_MC) --n $(MC_N) --set 'disturbances=[$(CASE1_GEN)]' --out results/unload-pull/generalized
	$(UP_MC) --n $(MC_MUJOCO_N) --set 'disturbances=[$(CASE1)]' --set 'plant.engine="mujoco"' \
	  --set 'plant.contact_check="ideal"' --set 'plant.impact="pinned"' \
	  --set plant.event_samples=false --out results/unload-pull/mujoco-case1

# Does any controller recover case 1's pushes? (session 23, biped_codegen.recovery): for each
# draw of unload-pull's push row (run first if missing; about 6 min), whether torques exist
# that catch the pushed robot in two released steps on the strict ground, within the
# controller's planning margins, each found replayed on the hybrid plant open loop and tracked
# by LQR feedback on the exact state (session 24). About 11 min on 2 cores. In
# results/push-recovery/2-step/.
results/unload-pull/push/montecarlo.json: | codegen
	$(call PUSH_ROW,$(UP_MC),results/unload-pull/push)
push-recovery: codegen results/unload-pull/push/montecarlo.json
	$(VENV)/bin/biped push-recovery --from results/unload-pull/push --steps 2 \
	  --out results/push-recovery/2-step

# The observer that knows its sensors' noise (observer.kind = "kalman", session 25): at
# unload-pull's settings, the Kalman filter told theta3's rate variance 0.1 (rad/s)^2, with the
# friction's K1 as states, the controller reading its rates, the angle through a 50 ms
# complementary filter: case 1's noise, its angle noise alone, its rate noise alone, case 1
# without noise, and case 1 with the filter told every rate is exact (n = 100); the NDO's rows
# of the angle noise alone and the rate noise alone beside them. About 20 min on 2 cores. In
# results/kalman/<row>/.
KF_TABLE = kind="kalman",forces=true,q=10000.0,q_k=1000000.0
KF_ON = --set 'observer={$(KF_TABLE),r=[1e-6,1e-6,0.1,1e-6,1e-6]}' \
	--set controller.estimate.observer_rates=true \
	--set 'controller.estimate.measurement_filter=[0.05,0.0001]'
KF_EXACT = --set 'observer={$(KF_TABLE),r=[1e-6,1e-6,1e-6,1e-6,1e-6]}' \
	--set controller.estimate.observer_rates=true
NDO_MF = --set 'controller.estimate.measurement_filter=[0.05,0.01]'
kalman: codegen
	$(UP_MC) --n $(MC_N) $(KF_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.1)]' \
	  --out results/kalman/noise
	$(UP_MC) --n $(MC_N) $(KF_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.0)]' \
	  --out results/kalman/angle-noise
	$(UP_MC) --n $(MC_N) $(KF_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.0,0.1)]' \
	  --out results/kalman/rate-noise
	$(UP_MC) --n $(MC_N) $(NDO_MF) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.0)]' \
	  --out results/kalman/ndo-angle-noise
	$(UP_MC) --n $(MC_N) $(NDO_MF) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.0,0.1)]' \
	  --out results/kalman/ndo-rate-noise
	$(UP_MC) --n $(MC_N) $(KF_ON) --set 'disturbances=[$(CASE1)]' --out results/kalman/case1
	$(UP_MC) --n $(MC_N) $(KF_EXACT) --set 'disturbances=[$(CASE1)]' \
	  --out results/kalman/case1-exact-rates

# The Kalman filter reading the base foot's force and ankle torque as well (observer.r_force,
# session 26): kalman's rows with r_force = (50 N^2, 50 N^2, 50 (N m)^2) and q_bias
# 3000 (N^2/s, (N m)^2/s), and the push (paired, the filter told every rate is exact)
# (n = 100). About 40 min on 2 cores. In results/kalman-read/<row>/.
KF_READ = r_force=[50.0,50.0,50.0],q_bias=3000.0
KFR_ON = --set 'observer={$(KF_TABLE),$(KF_READ),r=[1e-6,1e-6,0.1,1e-6,1e-6]}' \
	--set controller.estimate.observer_rates=true \
	--set 'controller.estimate.measurement_filter=[0.05,0.0001]'
KFR_EXACT = --set 'observer={$(KF_TABLE),$(KF_READ),r=[1e-6,1e-6,1e-6,1e-6,1e-6]}' \
	--set controller.estimate.observer_rates=true
# ... and with the readings' scale as a state (q_scale), the noise and case 1 without noise.
KFS_ON = --set 'observer={$(KF_TABLE),$(KF_READ),q_scale=0.0001,r=[1e-6,1e-6,0.1,1e-6,1e-6]}' \
	--set controller.estimate.observer_rates=true \
	--set 'controller.estimate.measurement_filter=[0.05,0.0001]'
kalman-read: codegen
	$(UP_MC) --n $(MC_N) $(KFR_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.1)]' \
	  --out results/kalman-read/noise
	$(UP_MC) --n $(MC_N) $(KFR_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.0)]' \
	  --out results/kalman-read/angle-noise
	$(UP_MC) --n $(MC_N) $(KFR_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.0,0.1)]' \
	  --out results/kalman-read/rate-noise
	$(UP_MC) --n $(MC_N) $(KFR_ON) --set 'disturbances=[$(CASE1)]' --out results/kalman-read/case1
	$(UP_MC) --n $(MC_N) $(KFR_EXACT) --set 'disturbances=[$(CASE1)]' \
	  --out results/kalman-read/case1-exact-rates
	$(call PUSH_ROW,$(UP_MC) $(KFR_EXACT),results/kalman-read/push)
	$(UP_MC) --n $(MC_N) $(KFS_ON) --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.1)]' \
	  --out results/kalman-read/noise-scaled
	$(UP_MC) --n $(MC_N) $(KFS_ON) --set 'disturbances=[$(CASE1)]' \
	  --out results/kalman-read/case1-scaled

# The stop (session 27) at kalman-read's KFS_ON settings: once the last step has landed, the
# CoM braked at up to rest_accel_max 1.2 m/s^2 instead of the walk's speed_accel_max 0.6: the
# noise (n = MC_N) and case 1 without noise (n = MC_STRICT_N); rest_accel_max at -10 % and
# +10 % (n = MC_NB_N, the first draws of both); the CoM pulled to rest_x 0.07 m ahead of the
# front ankle at rest_pull 1/s (eq. 8 off then) instead of the brake, and with it (n = MC_N).
# About 45 min on 2 cores. In results/stop-rest/<row>/
STOP_BRAKE = --set controller.contact.rest_accel_max=1.2
STOP_PULL = --set controller.contact.rest_pull=1.0 --set controller.contact.rest_x=0.07
STOP_MC = $(UP_MC) $(KFS_ON)
STOP_NOISE = --set 'disturbances=[$(CASE1),$(call NL_NOISE,0.01,0.1)]'
stop-rest: codegen
	$(STOP_MC) --n $(MC_N) $(STOP_BRAKE) $(STOP_NOISE) --out results/stop-rest/noise
	$(STOP_MC) --n $(MC_STRICT_N) $(STOP_BRAKE) --set 'disturbances=[$(CASE1)]' \
	  --out results/stop-rest/case1
	for a in 1.08 1.32; do \
	  $(STOP_MC) --n $(MC_NB_N) --set controller.contact.rest_accel_max=$$a $(STOP_NOISE) \
	    --out results/stop-rest/noise-brake-$$a || exit 1; \
	  $(STOP_MC) --n $(MC_NB_N) --set controller.contact.rest_accel_max=$$a \
	    --set 'disturbances=[$(CASE1)]' --out results/stop-rest/case1-brake-$$a || exit 1; \
	done
	$(STOP_MC) --n $(MC_N) $(STOP_PULL) $(STOP_NOISE) --out results/stop-rest/noise-pull
	$(STOP_MC) --n $(MC_N) $(STOP_PULL) --set 'disturbances=[$(CASE1)]' \
	  --out results/stop-rest/case1-pull
	$(STOP_MC) --n $(MC_N) $(STOP_PULL) $(STOP_BRAKE) $(STOP_NOISE) \
	  --out results/stop-rest/noise-pull-brake
	$(STOP_MC) --n $(MC_N) $(STOP_PULL) $(STOP_BRAKE) --set 'disturbances=[$(CASE1)]' \
	  --out results/stop-rest/case1-pull-brake

# The rear foot held between control steps (session 28) on stop-rest's main row (the brake):
# between control steps, where no lift-off is asked, the inner loop's projection keeps the
# rear foot's cone where its torques would pull it by the model. The noise (n = MC_N at
# MC_SEED, and n = MC_STRICT_N more at seed MC_SEED + 1, session 29) and case 1 without noise
# (n = MC_STRICT_N). About 35 min on 2 cores. In
# results/rear-hold/<row>/
HOLD = --set controller.contact.inner_rear_hold=true
rear-hold: codegen
	$(STOP_MC) --n $(MC_N) $(STOP_BRAKE) $(HOLD) $(STOP_NOISE) --out results/rear-hold/noise
	$(STOP_MC) --n $(MC_STRICT_N) $(STOP_BRAKE) $(HOLD) --set 'disturbances=[$(CASE1)]' \
	  --out results/rear-hold/case1
	$(STOP_MC) --n $(MC_STRICT_N) --seed $$(($(MC_SEED) + 1)) $(STOP_BRAKE) $(HOLD) \
	  $(STOP_NOISE) --out results/rear-hold/noise-seed2

# The torso held nearer upright and its angle read through the filter's rates (session 29),
# on rear-hold's rows: w_torso_angle 4800 per rad^2 (1200) and the torso angle's sensor filter
# at tau_angle 0.2 s (0.05) integrating the Kalman filter's rates
# (estimate.filter_observer_rates). The noise (n = MC_N at MC_SEED, and n = MC_STRICT_N more at
# seed MC_SEED + 1), case 1 without noise (n = MC_STRICT_N), the noise at the -10 % / +10 %
# neighbours of w_torso_angle and tau_angle, with each of the two changes alone, and with both
# but the filter not integrating the rates (n = MC_N each). About 65 min on 2 cores. In
# results/torso-upright/<row>/
TU_MC = $(STOP_MC) $(STOP_BRAKE) $(HOLD) --set controller.estimate.filter_observer_rates=true
TU_W = --set controller.departures.w_torso_angle=4800
TU_F = --set 'controller.estimate.measurement_filter=[0.2,0.0001]'
torso-upright: codegen
	$(TU_MC) --n $(MC_N) $(TU_W) $(TU_F) $(STOP_NOISE) --out results/torso-upright/noise
	$(TU_MC) --n $(MC_STRICT_N) $(TU_W) $(TU_F) --set 'disturbances=[$(CASE1)]' \
	  --out results/torso-upright/case1
	$(TU_MC) --n $(MC_STRICT_N) --seed $$(($(MC_SEED) + 1)) $(TU_W) $(TU_F) $(STOP_NOISE) \
	  --out results/torso-upright/noise-seed2
	for w in 4320 5280; do \
	  $(TU_MC) --n $(MC_N) --set controller.departures.w_torso_angle=$$w $(TU_F) \
	    $(STOP_NOISE) --out results/torso-upright/noise-w$$w || exit 1; \
	done
	for a in 0.18 0.22; do \
	  $(TU_MC) --n $(MC_N) $(TU_W) --set "controller.estimate.measurement_filter=[$$a,0.0001]" \
	    $(STOP_NOISE) --out results/torso-upright/noise-tau$$a || exit 1; \
	done
	$(TU_MC) --n $(MC_N) $(TU_F) $(STOP_NOISE) --out results/torso-upright/noise-filter-only
	$(STOP_MC) $(STOP_BRAKE) $(HOLD) --n $(MC_N) $(TU_W) $(STOP_NOISE) \
	  --out results/torso-upright/noise-weight-only
	$(STOP_MC) $(STOP_BRAKE) $(HOLD) --n $(MC_N) $(TU_W) $(TU_F) $(STOP_NOISE) \
	  --out results/torso-upright/noise-no-rates


# The Kalman filter's whole estimate held across an impact (session 31): on torso-upright's
# main rows, observer.friction_at_impact "held" (the fitted friction's term no longer flips
# with the rates the filter restarts from), alone and with the K1 states reverting to 0 at
# observer.k_reversion 1/s. Each: the noise (n = MC_N at MC_SEED, n = MC_STRICT_N at seed
# MC_SEED + 1) and case 1 without noise (n = MC_STRICT_N). About 55 min on 2 cores. In
# results/friction-held/<row>/
FH = --set observer.friction_at_impact=held
FH_ROWS = $(TU_MC) --n $(MC_N) $(TU_W) $(TU_F) $(STOP_NOISE) $(1) \
	  --out results/friction-held/noise$(2) && \
	$(TU_MC) --n $(MC_STRICT_N) --seed $$(($(MC_SEED) + 1)) $(TU_W) $(TU_F) $(STOP_NOISE) $(1) \
	  --out results/friction-held/noise-seed2$(2) && \
	$(TU_MC) --n $(MC_STRICT_N) $(TU_W) $(TU_F) --set 'disturbances=[$(CASE1)]' $(1) \
	  --out results/friction-held/case1$(2)
friction-held: codegen
	$(call FH_ROWS,$(FH),)
	$(call FH_ROWS,$(FH) --set observer.k_reversion=1.0,-kr1)
