# Pepper coaches one person through a set of squats with side arm raises.
#
# Edit this file, then check it:  coach behaviour validate behaviours/squat_coach.yaml
# and look at it:                 coach behaviour diagram behaviours/squat_coach.yaml
#
# States nest; a nested state's full name joins the path with "_" (session_exercise_rep),
# so a state's own name is lower-case letters and digits only. Under "on" (quoted: YAML 1.1
# tools such as PyYAML read a bare on: as the boolean true), each trigger
# names where to go: a state name (looked up among the state's children, then siblings,
# then outward), a full name, or "history" (back where a "history: true" state was
# entered from). Several alternatives are tried in order; the first whose "if" conditions
# all hold (and no "unless" holds) wins. A trigger on a parent state applies to all its
# children unless a child answers it itself. On entry Pepper says the "say" phrase and
# plays the "gesture"; once both are done the state fires its "done" trigger, or its
# "on_failure" trigger when a robot call failed (without one, the timeout takes over);
# "rep_feedback: true" lists what the state says with the last repetition in the report;
# "timeout" fires its trigger if the state is not left in time.

name: squat_coach
initial: idle
languages: [en, de]

coaching:
  reps: 10              # repetitions in one exercise
  praise_every: 3       # praise after this many repetitions in a row without an issue
  correct_after: 2      # correct a joint once it was an issue in this many repetitions in a row
  issue_fraction: 0.3   # a joint is an issue in a repetition when red in this fraction of its frames
  language: en          # the language Pepper speaks unless the session chooses another
  exercise: squat       # the model's exercise coached (coach run/simulate/demo --exercise overrides it)

# The events the session fires at the machine (bus events, speech finished, timeouts).
triggers:
  start: the operator or the control queryable starts a session
  stop: the operator stops the session
  person_seen: a person is detected in the camera image
  positioned: every keypoint of the person is inside the frame
  not_positioned: keypoints are cut off or missing
  enrollment_done: the feedback service finished learning this user's body
  rep_done: the feedback service counted one more repetition
  feedback_done: Pepper finished saying the repetition count
  praise_done: Pepper finished praising
  correct_done: Pepper finished a correction
  farewell_done: Pepper finished saying goodbye
  robot_failed: a robot call of the state (speech or gesture) failed
  person_lost: nobody is visible any more
  person_back: the person is visible again
  service_lost: the feedback service's liveliness token disappeared
  service_back: the feedback service is up again
  body_changed: a known user's first frame is farther than d_t,learning from their subnodes
  timeout: a state's own timer ran out

# The questions transitions may ask; the session implements each as a method or property.
conditions:
  is_positioned: the person is fully in the frame right now
  in_view: every joint of the person is in the frame right now, though they may stand off-centre or turned
  needs_enrollment: the user has no stored subnodes yet (first visit)
  issue_found: a joint was an issue in coaching.correct_after repetitions in a row
  praise_due: coaching.praise_every repetitions in a row without an issue
  all_reps_done: coaching.reps repetitions are done

states:
  idle:
    description: waiting for a session to start; Pepper stands still
    "on":
      start: session

  session:
    description: one coaching session with one person
    initial: greet
    "on":
      stop: farewell
      service_lost: paused
    states:
      greet:
        say: greet
        gesture: wave
        timeout: {seconds: 30, trigger: timeout}
        "on":
          person_seen:
            - {to: enrollment, if: [is_positioned, needs_enrollment]}
            - {to: exercise, if: is_positioned}
            - positioning
          timeout: farewell

      positioning:
        description: the tablet mirrors the camera; the person steps until no keypoint is cut off
        say: position
        gesture: frame
        timeout: {seconds: 12, trigger: timeout}
        "on":
          positioned:
            - {to: enrollment, if: needs_enrollment}
            - exercise
          timeout:                      # after one hint, whoever is wholly in view is coached where they stand
            - {to: enrollment, if: [in_view, needs_enrollment]}
            - {to: exercise, if: in_view}
            - positioning               # cut off: repeat the hint
          person_lost: waiting

      enrollment:
        description: the user squats slowly while the Subnode-GWR learns their body
        say: enroll
        gesture: armraise
        timeout: {seconds: 90, trigger: timeout}
        "on":
          enrollment_done: exercise
          not_positioned: positioning
          person_lost: waiting
          timeout: positioning

      exercise:
        description: the counted set; joints are drawn green/red on the tablet
        initial: rep
        say: exercise
        "on":
          not_positioned: positioning
          person_lost: waiting
          body_changed: enrollment     # the body no longer fits the stored subnodes: learn it again
        states:
          rep:
            description: the user performs a repetition
            timeout: {seconds: 30, trigger: timeout}
            "on":
              rep_done: feedback
              timeout: positioning      # no repetition for a while: check the framing
          feedback:
            description: Pepper counts the repetition aloud and decides what comes next
            say: count
            done: feedback_done
            on_failure: robot_failed
            rep_feedback: true
            timeout: {seconds: 4, trigger: feedback_done}
            "on":
              feedback_done: &after_count
                - {to: correct, if: issue_found}
                - {to: praise, if: praise_due}
                - {to: praise, if: all_reps_done}
                - rep
              robot_failed: *after_count  # the count was not said: go on all the same

      praise:
        say: praise
        gesture: cheer
        done: praise_done
        on_failure: robot_failed
        rep_feedback: true
        timeout: {seconds: 8, trigger: praise_done}
        "on":
          praise_done: &after_words
            - {to: farewell, if: all_reps_done}
            - exercise
          robot_failed: *after_words
          person_lost: waiting

      correct:
        description: hint at the dominant issue, the joint most often red
        say: correct
        gesture: point
        done: correct_done
        on_failure: robot_failed
        rep_feedback: true
        timeout: {seconds: 8, trigger: correct_done}
        "on":
          correct_done: *after_words
          robot_failed: *after_words
          person_lost: waiting

      waiting:
        description: the person left the image; resume where we were when they come back
        history: true
        say: where
        timeout: {seconds: 30, trigger: timeout}
        "on":
          person_back: history
          timeout: farewell

      farewell:
        say: farewell
        gesture: wave
        done: farewell_done
        on_failure: robot_failed
        timeout: {seconds: 10, trigger: farewell_done}
        "on":
          farewell_done: idle
          robot_failed: idle
          stop: idle

  paused:
    description: the feedback service is gone; resume where we were when it is back
    history: true
    say: pause
    timeout: {seconds: 60, trigger: timeout}
    "on":
      service_back: history
      stop: idle
      timeout: idle

# Placeholders in {braces} are filled by the session (coach behaviour validate lists them).
# {joint} names the issue with the phrase joint_<issue> below (the issue's own name without one).
# {move}, {main_issue} and {progress} are themselves the phrases move_*, issue_* and progress_*
# below. A phrase K_one (K_zero) is said instead of K when the number K counts ({remaining},
# else {count}) is 1 (0).
phrases:
  greet:
    en: ["Hello {user}! Let's do some squats together.", "Hi {user}, nice to see you. Ready for a workout?"]
    de: ["Hallo {user}! Lass uns zusammen Kniebeugen machen.", "Hi {user}, schön dich zu sehen. Bereit fürs Training?"]
  position:
    en: ["Please {move}, until you see your whole body on my tablet.", "Almost there: please {move}."]
    de: ["Bitte {move}, bis du dich ganz auf meinem Tablet siehst.", "Fast geschafft: bitte {move}."]
  move_left:
    en: ["take a step to your left", "move a little to your left"]
    de: ["geh einen Schritt nach links", "geh ein wenig nach links"]
  move_right:
    en: ["take a step to your right", "move a little to your right"]
    de: ["geh einen Schritt nach rechts", "geh ein wenig nach rechts"]
  move_back:
    en: ["take a step back", "step back a little"]
    de: ["geh einen Schritt zurück", "geh ein Stück zurück"]
  move_closer:
    en: ["take a step towards me", "come a little closer"]
    de: ["komm einen Schritt näher", "komm ein wenig näher"]
  move_turn_left:
    en: ["turn a little to your left, to face me", "turn slightly to your left"]
    de: ["dreh dich ein wenig nach links, zu mir hin", "dreh dich leicht nach links"]
  move_turn_right:
    en: ["turn a little to your right, to face me", "turn slightly to your right"]
    de: ["dreh dich ein wenig nach rechts, zu mir hin", "dreh dich leicht nach rechts"]
  move_still:
    en: ["stand still for a moment", "hold still for a second"]
    de: ["bleib kurz ruhig stehen", "halt kurz still"]
  move_view:
    en: ["come and stand in front of me", "step into my view"]
    de: ["stell dich vor mich", "komm in mein Blickfeld"]
  enroll:
    en: ["First, do one slow squat with your arms raised to the side, so I can learn how you move."]
    de: ["Mach zuerst eine langsame Kniebeuge und heb dabei die Arme seitlich, damit ich lerne, wie du dich bewegst."]
  exercise:
    en: ["Let's go: {remaining} squats to do.", "Keep going, {remaining} more."]
    de: ["Los geht's: noch {remaining} Kniebeugen.", "Weiter so, noch {remaining}."]
  exercise_one:
    en: ["Let's go: one squat to do.", "Keep going, one more."]
    de: ["Los geht's: noch eine Kniebeuge.", "Weiter so, noch eine."]
  count:
    en: ["{count}.", "That's {count}."]
    de: ["{count}.", "Das war {count}."]
  praise:
    en: ["Great job, {user}!", "Very good, {count} of {reps} done.", "Excellent form!"]
    de: ["Super gemacht, {user}!", "Sehr gut, {count} von {reps} geschafft.", "Ausgezeichnete Haltung!"]
  correct:
    en: ["Watch your {joint}.", "Careful with your {joint}, look at the red point on my tablet."]
    de: ["Achte auf dein {joint}.", "Vorsicht mit deinem {joint}, schau auf den roten Punkt auf meinem Tablet."]
  where:
    en: ["Where did you go? Come back in front of me.", "I can't see you any more."]
    de: ["Wo bist du hin? Komm wieder vor mich.", "Ich kann dich nicht mehr sehen."]
  pause:
    en: ["I need a moment.", "Just a moment, please."]
    de: ["Ich brauche einen Moment.", "Einen Moment bitte."]
  farewell:
    en: ["Well done, {user}! You did {count} squats. {main_issue} {progress} See you next time.",
         "That's it for today, {user}: {count} squats. {main_issue} {progress} Goodbye!"]
    de: ["Gut gemacht, {user}! Du hast {count} Kniebeugen geschafft. {main_issue} {progress} Bis zum nächsten Mal.",
         "Das war's für heute, {user}: {count} Kniebeugen. {main_issue} {progress} Tschüss!"]
  farewell_one:
    en: ["Well done, {user}! You did one squat. {main_issue} See you next time.",
         "That's it for today, {user}: one squat. {main_issue} Goodbye!"]
    de: ["Gut gemacht, {user}! Du hast eine Kniebeuge geschafft. {main_issue} Bis zum nächsten Mal.",
         "Das war's für heute, {user}: eine Kniebeuge. {main_issue} Tschüss!"]
  farewell_zero:
    en: ["See you next time, {user}!", "Goodbye, {user}!"]
    de: ["Bis zum nächsten Mal, {user}!", "Tschüss, {user}!"]
  joint_arms:
    en: ["arms"]
    de: ["Arme"]
  joint_head:
    en: ["head"]
    de: ["Kopf"]
  joint_legs:
    en: ["legs"]
    de: ["Beine"]
  joint_upper_body:
    en: ["upper body"]
    de: ["Oberkörper"]
  joint_feet:
    en: ["feet"]
    de: ["Füße"]
  joint_tempo:
    en: ["tempo"]
    de: ["Tempo"]
  issue_main:
    en: ["Next time, watch your {joint}.", "The thing to work on is your {joint}."]
    de: ["Achte nächstes Mal auf dein {joint}.", "Woran du arbeiten kannst: dein {joint}."]
  issue_none:
    en: ["Your form was clean.", "I saw no mistakes."]
    de: ["Deine Haltung war sauber.", "Ich habe keine Fehler gesehen."]
  progress_better:
    en: ["You got better from the first squat to the last.", "Your form improved as you went."]
    de: ["Du bist von der ersten bis zur letzten Kniebeuge besser geworden.", "Deine Haltung wurde immer besser."]
  progress_worse:
    en: ["You got a little tired towards the end.", "Your form slipped a little at the end."]
    de: ["Zum Schluss wurdest du etwas müde.", "Am Ende ließ deine Haltung etwas nach."]
  progress_same:
    en: ["You kept your form steady.", "You stayed consistent."]
    de: ["Du bist gleichmäßig geblieben.", "Deine Haltung blieb gleich."]
  progress_none:
    en: ["", ""]
    de: ["", ""]

# Arm-only animations for ALMotion.angleInterpolation(names, angles, times, True):
# per joint, angles in radians and the times (seconds from the start) they are reached.
# Each ends back in Pepper's rest pose of the arm.
gestures:
  wave:
    description: the right hand waves hello
    joints:
      RShoulderPitch: {angles: [-0.6, -0.6, 1.55], times: [1.0, 3.0, 4.2]}
      RShoulderRoll: {angles: [-0.35, -0.35, -0.15], times: [1.0, 3.0, 4.2]}
      RElbowYaw: {angles: [1.4, 1.2], times: [1.0, 4.2]}
      RElbowRoll: {angles: [1.0, 0.4, 1.0, 0.4, 0.5], times: [1.0, 1.6, 2.2, 2.8, 4.2]}
      RHand: {angles: [1.0, 0.6], times: [1.0, 4.2]}
  frame:
    description: both arms open a little, showing the space to stand in
    joints:
      LShoulderPitch: {angles: [0.9, 0.9, 1.55], times: [1.2, 2.6, 3.6]}
      LShoulderRoll: {angles: [0.7, 0.7, 0.15], times: [1.2, 2.6, 3.6]}
      RShoulderPitch: {angles: [0.9, 0.9, 1.55], times: [1.2, 2.6, 3.6]}
      RShoulderRoll: {angles: [-0.7, -0.7, -0.15], times: [1.2, 2.6, 3.6]}
      LHand: {angles: [1.0, 0.6], times: [1.2, 3.6]}
      RHand: {angles: [1.0, 0.6], times: [1.2, 3.6]}
  armraise:
    description: shows the side arm raise of the exercise
    joints:
      LShoulderPitch: {angles: [1.55, 1.55, 1.55], times: [1.0, 2.5, 4.0]}
      LShoulderRoll: {angles: [0.15, 1.4, 0.15], times: [1.0, 2.5, 4.0]}
      LElbowRoll: {angles: [-0.1, -0.1, -0.5], times: [1.0, 2.5, 4.0]}
      RShoulderPitch: {angles: [1.55, 1.55, 1.55], times: [1.0, 2.5, 4.0]}
      RShoulderRoll: {angles: [-0.15, -1.4, -0.15], times: [1.0, 2.5, 4.0]}
      RElbowRoll: {angles: [0.1, 0.1, 0.5], times: [1.0, 2.5, 4.0]}
  cheer:
    description: both fists go up
    joints:
      LShoulderPitch: {angles: [-0.8, -0.8, 1.55], times: [0.9, 2.0, 3.2]}
      RShoulderPitch: {angles: [-0.8, -0.8, 1.55], times: [0.9, 2.0, 3.2]}
      LElbowRoll: {angles: [-1.2, -1.2, -0.5], times: [0.9, 2.0, 3.2]}
      RElbowRoll: {angles: [1.2, 1.2, 0.5], times: [0.9, 2.0, 3.2]}
      LHand: {angles: [0.1, 0.1, 0.6], times: [0.9, 2.0, 3.2]}
      RHand: {angles: [0.1, 0.1, 0.6], times: [0.9, 2.0, 3.2]}
  point:
    description: the right hand points towards the tablet
    joints:
      RShoulderPitch: {angles: [0.8, 0.8, 1.55], times: [1.0, 2.5, 3.5]}
      RShoulderRoll: {angles: [-0.05, -0.05, -0.15], times: [1.0, 2.5, 3.5]}
      RElbowYaw: {angles: [0.4, 0.4, 1.2], times: [1.0, 2.5, 3.5]}
      RElbowRoll: {angles: [1.3, 1.3, 0.5], times: [1.0, 2.5, 3.5]}
      RWristYaw: {angles: [-1.0, -1.0, 0.0], times: [1.0, 2.5, 3.5]}
