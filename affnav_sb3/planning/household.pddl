; Abstract household domain for affordance mining (paper Sec. 2.3, Algorithm 1).
;
; STRIPS + :typing only, because pyperplan has no negative preconditions and no
; conditional effects:
;   * every boolean state has a complementary predicate pair
;     (open/closed, on/off, dirty/clean, hot/cold/roomtemp, holding/handempty);
;   * the physics of AI2-THOR (a closed microwave that is on heats what is inside,
;     closing a fridge cools, a running faucet cleans the basin below it, ...) is
;     written as explicit actions whose preconditions are the physical conditions;
;   * goals with an existential ("on SOME receptacle that accepts it") are reached
;     through the goal-marking actions mark-placed / mark-stored.
; Receptacles that cannot be opened (Toaster, SinkBasin, Pan, ...) start (open)
; and can never be closed, since close needs (openable ?r).
; Two restrictions keep plans in the order that an event-driven simulator needs
; (load, close, then switch on) without effects the simulator might not share:
;   (switchable ?r): an openable appliance (Microwave) is switched on only when closed;
;   (loadable ?r):   an appliance (Toaster, Microwave) is loaded only while off.
; Other tools start switchable/loadable and stay so. A burner or faucet that is
; already on works on what is put under it later (AI2-THOR's heat and water sources).
; The geometry is not modelled: (over ?faucet ?basin) is asserted for every
; visible pair and the simulator rejects the plans that do not fit.

(define (domain household)
  (:requirements :strips :typing)
  (:types item tool - object)

  (:predicates
    ; static facts about the target
    (heatable ?o - item) (coolable ?o - item) (cleanable ?o - item)
    ; static facts about the tools
    (in-receptacle ?r - tool) (on-receptacle ?r - tool) (accepts ?r - tool ?o - item)
    (openable ?r - tool) (toggleable ?r - tool)
    (microwave ?r - tool) (toaster ?r - tool) (stove ?r - tool) (fridge ?r - tool)
    (faucet ?r - tool) (basin ?r - tool) (vessel ?r - tool)
    (over ?f - tool ?b - tool) (vessel-on ?v - tool ?b - tool)
    ; fluents
    (holding ?o - item) (handempty)
    (inside ?o - item ?r - tool) (on-top ?o - item ?r - tool)
    (open ?r - tool) (closed ?r - tool)
    (on ?r - tool) (off ?r - tool)
    (switchable ?r - tool) (loadable ?r - tool)
    (hot ?o - item) (cold ?o - item) (roomtemp ?o - item)
    (dirty ?o - item) (clean ?o - item)
    ; goal markers
    (placed ?o - item) (stored ?o - item))

  ; --- hand ------------------------------------------------------------------
  (:action pickup
    :parameters (?o - item ?r - tool)
    :precondition (and (handempty) (inside ?o ?r) (open ?r))
    :effect (and (holding ?o) (not (handempty)) (not (inside ?o ?r))))

  (:action pickup-from-top
    :parameters (?o - item ?r - tool)
    :precondition (and (handempty) (on-top ?o ?r))
    :effect (and (holding ?o) (not (handempty)) (not (on-top ?o ?r))))

  (:action put-in
    :parameters (?o - item ?r - tool)
    :precondition (and (holding ?o) (in-receptacle ?r) (accepts ?r ?o) (open ?r)
                       (loadable ?r))
    :effect (and (inside ?o ?r) (handempty) (not (holding ?o))))

  (:action put-on
    :parameters (?o - item ?r - tool)
    :precondition (and (holding ?o) (on-receptacle ?r) (accepts ?r ?o))
    :effect (and (on-top ?o ?r) (handempty) (not (holding ?o))))

  ; --- articulation (allowed while holding, as in AI2-THOR) --------------------
  (:action open
    :parameters (?r - tool)
    :precondition (and (openable ?r) (closed ?r))
    :effect (and (open ?r) (not (closed ?r)) (not (switchable ?r))))

  (:action close
    :parameters (?r - tool)
    :precondition (and (openable ?r) (open ?r))
    :effect (and (closed ?r) (not (open ?r)) (switchable ?r)))

  (:action toggle-on
    :parameters (?r - tool)
    :precondition (and (toggleable ?r) (off ?r) (switchable ?r))
    :effect (and (on ?r) (not (off ?r)) (not (loadable ?r))))

  (:action toggle-off
    :parameters (?r - tool)
    :precondition (and (toggleable ?r) (on ?r))
    :effect (and (off ?r) (not (on ?r)) (loadable ?r)))

  ; --- physical effects --------------------------------------------------------
  (:action heat-microwave
    :parameters (?o - item ?m - tool)
    :precondition (and (heatable ?o) (microwave ?m) (inside ?o ?m) (closed ?m) (on ?m))
    :effect (and (hot ?o) (not (cold ?o)) (not (roomtemp ?o))))

  (:action heat-toaster
    :parameters (?o - item ?t - tool)
    :precondition (and (heatable ?o) (toaster ?t) (inside ?o ?t) (on ?t))
    :effect (and (hot ?o) (not (cold ?o)) (not (roomtemp ?o))))

  ; a burner heats what is in a Pan/Pot standing on it, never the bare target
  (:action heat-stove
    :parameters (?o - item ?v - tool ?b - tool)
    :precondition (and (heatable ?o) (vessel ?v) (stove ?b) (vessel-on ?v ?b)
                       (inside ?o ?v) (on ?b))
    :effect (and (hot ?o) (not (cold ?o)) (not (roomtemp ?o))))

  (:action cool-fridge
    :parameters (?o - item ?f - tool)
    :precondition (and (coolable ?o) (fridge ?f) (inside ?o ?f) (closed ?f))
    :effect (and (cold ?o) (not (hot ?o)) (not (roomtemp ?o))))

  (:action clean-faucet
    :parameters (?o - item ?f - tool ?b - tool)
    :precondition (and (cleanable ?o) (dirty ?o) (faucet ?f) (basin ?b) (over ?f ?b)
                       (inside ?o ?b) (on ?f))
    :effect (and (clean ?o) (not (dirty ?o))))

  ; --- goal markers (STRIPS goals cannot say "some receptacle") ---------------
  (:action mark-placed
    :parameters (?o - item ?r - tool)
    :precondition (and (on-top ?o ?r) (on-receptacle ?r))
    :effect (and (placed ?o)))

  (:action mark-stored
    :parameters (?o - item ?r - tool)
    :precondition (and (inside ?o ?r) (openable ?r) (closed ?r))
    :effect (and (stored ?o))))
