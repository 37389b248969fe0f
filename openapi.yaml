openapi: 3.1.0
info:
  title: MonteScan
  description: 'Indoor scans to floor plans (MonteFloor: MCTS with refinement over room proposals).


    Submit a scan to `POST /floorplan`; the answer is `202 Accepted` with the job and its `Location`.

    Poll `GET /jobs/{id}` (honour `Retry-After`) until `status` is `succeeded`, `failed` or `canceled`

    (the status enum is extensible), then fetch `GET /jobs/{id}/result`. Errors are RFC 9457

    `application/problem+json`. Authenticate with `Authorization: Bearer <key>` (`montescan keys create`).

    '
  version: 0.1.0
paths:
  /floorplan:
    post:
      summary: Submit a scan for a floor plan
      description: Queue MonteFloor on an upload; answers 202 with the job and its Location.
      operationId: submit_floorplan_floorplan_post
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Idempotency-Key
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_submit_floorplan_floorplan_post'
      responses:
        '202':
          description: 'Accepted: the job resource; follow Location.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobResource'
          headers:
            Location:
              schema:
                type: string
              description: URL of the job.
            Retry-After:
              schema:
                type: integer
              description: Seconds before polling.
        '400':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Bad Request
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '413':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Request Entity Too Large
        '422':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unprocessable Entity
        '429':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Too Many Requests
        '503':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Service Unavailable
  /layout:
    post:
      summary: 'Submit an image for a 3D layout (not available yet: 501 after validation)'
      description: Validate a layout request; the MonteRoom pipeline is not part of this release (501).
      operationId: submit_layout_layout_post
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Idempotency-Key
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_submit_layout_layout_post'
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobResource'
        '400':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Bad Request
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '413':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Request Entity Too Large
        '422':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unprocessable Entity
        '429':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Too Many Requests
        '503':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Service Unavailable
        '501':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Implemented
  /jobs/{job_id}:
    get:
      summary: Get Job
      description: The job's status, stage, progress, message and links; Retry-After while unfinished.
      operationId: get_job_jobs__job_id__get
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          title: Job Id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobResource'
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '404':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
    delete:
      summary: Cancel Job
      description: 'Cancel: a queued job is canceled at once (200); a running one stops at its next check (202).'
      operationId: cancel_job_jobs__job_id__delete
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          title: Job Id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobResource'
        '202':
          description: Cancellation requested.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobResource'
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '404':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '409':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /jobs:
    get:
      summary: List Jobs
      description: The caller's jobs, newest first, one page at a time (keyset pagination).
      operationId: list_jobs_jobs_get
      security:
      - HTTPBearer: []
      parameters:
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          maximum: 100
          minimum: 1
          default: 20
          title: Limit
      - name: cursor
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            maxLength: 100
          - type: 'null'
          description: From a previous page's next_cursor.
          title: Cursor
        description: From a previous page's next_cursor.
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobList'
        '400':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Bad Request
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /jobs/{job_id}/result:
    get:
      summary: Get Result
      description: 'The result of a succeeded job: GeoJSON for floor plans, glTF binary for layouts.'
      operationId: get_result_jobs__job_id__result_get
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          title: Job Id
      - name: format
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            maxLength: 20
          - type: 'null'
          description: geojson (floor plans) or glb (layouts).
          title: Format
        description: geojson (floor plans) or glb (layouts).
      responses:
        '200':
          description: The result.
          content:
            application/geo+json: {}
            model/gltf-binary: {}
        '400':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Bad Request
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '404':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '409':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Conflict
        '410':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Gone
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /jobs/{job_id}/artifacts/{name}:
    get:
      summary: Get Artifact
      description: A named artifact of a job (e.g. ``preview.png``).
      operationId: get_artifact_jobs__job_id__artifacts__name__get
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          title: Job Id
      - name: name
        in: path
        required: true
        schema:
          type: string
          title: Name
      responses:
        '200':
          description: The artifact.
          content:
            image/png: {}
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '404':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '410':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Gone
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /jobs/{job_id}/webhooks:
    get:
      summary: Get Deliveries
      description: 'The webhook delivery log of a job: every event and each attempt.'
      operationId: get_deliveries_jobs__job_id__webhooks_get
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          title: Job Id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DeliveryLog'
        '401':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Unauthorized
        '404':
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
          description: Not Found
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /healthz:
    get:
      summary: Healthz
      description: Liveness and database reachability.
      operationId: healthz_healthz_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '503':
          description: Service Unavailable
          content:
            application/problem+json: {}
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
webhooks:
  job.succeeded:
    post:
      summary: job.succeeded event
      description: Sent to a job's callback_url, signed per Standard Webhooks (webhook-id, -timestamp, -signature).
      operationId: webhook_job_succeeded
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/WebhookEvent'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema: {}
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  job.failed:
    post:
      summary: job.failed event
      description: Sent to a job's callback_url, signed per Standard Webhooks (webhook-id, -timestamp, -signature).
      operationId: webhook_job_failed
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/WebhookEvent'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema: {}
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  job.canceled:
    post:
      summary: job.canceled event
      description: Sent to a job's callback_url, signed per Standard Webhooks (webhook-id, -timestamp, -signature).
      operationId: webhook_job_canceled
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/WebhookEvent'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema: {}
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  job.progress:
    post:
      summary: job.progress event
      description: Sent to a job's callback_url, signed per Standard Webhooks (webhook-id, -timestamp, -signature).
      operationId: webhook_job_progress
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/WebhookEvent'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema: {}
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
components:
  schemas:
    Artifact:
      properties:
        name:
          type: string
          title: Name
        media_type:
          type: string
          title: Media Type
        bytes:
          type: integer
          title: Bytes
        href:
          type: string
          title: Href
      type: object
      required:
      - name
      - media_type
      - bytes
      - href
      title: Artifact
    Body_submit_floorplan_floorplan_post:
      properties:
        file:
          type: string
          format: binary
          contentMediaType: application/octet-stream
          title: File
          description: Point cloud (PLY, LAS/LAZ, E57, XYZ/PTS, NPY) or a map image.
        input_kind:
          anyOf:
          - type: string
            enum:
            - pointcloud
            - density
            - occupancy
          - type: 'null'
          title: Input Kind
          description: 'What the file is; default: detected from its content.'
        method:
          type: string
          enum:
          - full
          - mcts
          - dp
          - classical
          title: Method
          description: 'full: MCTS with refinement (the paper); mcts: no refinement; dp: greedy; classical.'
          default: full
        iterations:
          anyOf:
          - type: integer
            maximum: 100000.0
            minimum: 1.0
          - type: 'null'
          title: Iterations
          description: MCTS iterations (the paper's N).
        seconds:
          anyOf:
          - type: number
            maximum: 86400.0
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Seconds
          description: Wall-clock budget of the whole run, seconds.
        seed:
          type: integer
          maximum: 2147483647.0
          minimum: 0.0
          title: Seed
          default: 0
        refine:
          type: boolean
          title: Refine
          description: Refine selected proposals by gradient descent.
          default: true
        search:
          type: boolean
          title: Search
          description: 'Run the MCTS search (false: greedy selection).'
          default: true
        up_axis:
          anyOf:
          - type: string
            enum:
            - x
            - y
            - z
            - -x
            - -y
            - -z
          - type: 'null'
          title: Up Axis
          description: Up axis of a point cloud; default z.
        units:
          type: string
          enum:
          - m
          - cm
          - mm
          - ft
          - in
          title: Units
          description: Units of the input coordinates.
          default: m
        resolution_m:
          anyOf:
          - type: number
            maximum: 1.0
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Resolution M
          description: Map resolution, metres per pixel.
        callback_url:
          anyOf:
          - type: string
            maxLength: 2000
          - type: 'null'
          title: Callback Url
          description: Webhook URL for job events.
        callback_events:
          anyOf:
          - type: string
            maxLength: 200
          - type: 'null'
          title: Callback Events
          description: Comma-separated events; default succeeded,failed,canceled.
      type: object
      required:
      - file
      title: Body_submit_floorplan_floorplan_post
    Body_submit_layout_layout_post:
      properties:
        image:
          type: string
          format: binary
          contentMediaType: application/octet-stream
          title: Image
          description: RGB image (PNG, JPEG, WebP, TIFF).
        depth:
          anyOf:
          - type: string
            format: binary
            contentMediaType: application/octet-stream
          - type: 'null'
          title: Depth
          description: Optional depth image (16-bit PNG).
        depth_scale:
          type: number
          maximum: 100000.0
          exclusiveMinimum: 0.0
          title: Depth Scale
          description: 'Depth units per metre (1000: mm).'
          default: 1000.0
        intrinsics:
          anyOf:
          - type: string
            maxLength: 2000
          - type: 'null'
          title: Intrinsics
          description: 'JSON: {"fx","fy","cx","cy"} or a 3x3 matrix.'
        iterations:
          anyOf:
          - type: integer
            maximum: 100000.0
            minimum: 1.0
          - type: 'null'
          title: Iterations
        seconds:
          anyOf:
          - type: number
            maximum: 86400.0
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Seconds
        seed:
          type: integer
          maximum: 2147483647.0
          minimum: 0.0
          title: Seed
          default: 0
      type: object
      required:
      - image
      title: Body_submit_layout_layout_post
    DeliveryAttemptOut:
      properties:
        attempted_at:
          type: string
          format: date-time
          title: Attempted At
        status_code:
          anyOf:
          - type: integer
          - type: 'null'
          title: Status Code
        error:
          anyOf:
          - type: string
          - type: 'null'
          title: Error
        duration_ms:
          type: number
          title: Duration Ms
      type: object
      required:
      - attempted_at
      - status_code
      - error
      - duration_ms
      title: DeliveryAttemptOut
    DeliveryLog:
      properties:
        items:
          items:
            $ref: '#/components/schemas/DeliveryOut'
          type: array
          title: Items
      type: object
      required:
      - items
      title: DeliveryLog
    DeliveryOut:
      properties:
        id:
          type: string
          title: Id
          description: The webhook-id header value (same across retries).
        event:
          type: string
          title: Event
        url:
          type: string
          title: Url
        state:
          type: string
          enum:
          - pending
          - delivered
          - failed
          title: State
        attempts:
          items:
            $ref: '#/components/schemas/DeliveryAttemptOut'
          type: array
          title: Attempts
        next_attempt_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Next Attempt At
      type: object
      required:
      - id
      - event
      - url
      - state
      - attempts
      - next_attempt_at
      title: DeliveryOut
    HTTPValidationError:
      properties:
        detail:
          items:
            $ref: '#/components/schemas/ValidationError'
          type: array
          title: Detail
      type: object
      title: HTTPValidationError
    Health:
      properties:
        status:
          type: string
          const: ok
          title: Status
        database:
          type: string
          const: ok
          title: Database
        embedded:
          type: boolean
          title: Embedded
      type: object
      required:
      - status
      - database
      - embedded
      title: Health
    InvalidParam:
      properties:
        pointer:
          type: string
          title: Pointer
          description: JSON pointer to the invalid member, e.g. '#/iterations'.
        detail:
          type: string
          title: Detail
      type: object
      required:
      - pointer
      - detail
      title: InvalidParam
      description: One invalid part of a request, located by a JSON pointer into the request (form or query).
    JobInput:
      properties:
        name:
          type: string
          title: Name
        bytes:
          type: integer
          title: Bytes
        sha256:
          type: string
          title: Sha256
      type: object
      required:
      - name
      - bytes
      - sha256
      title: JobInput
    JobLinks:
      properties:
        self:
          type: string
          title: Self
        cancel:
          anyOf:
          - type: string
          - type: 'null'
          title: Cancel
        result:
          anyOf:
          - type: string
          - type: 'null'
          title: Result
        webhooks:
          type: string
          title: Webhooks
      type: object
      required:
      - self
      - webhooks
      title: JobLinks
    JobList:
      properties:
        items:
          items:
            $ref: '#/components/schemas/JobResource'
          type: array
          title: Items
        next_cursor:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Cursor
        next:
          anyOf:
          - type: string
          - type: 'null'
          title: Next
      type: object
      required:
      - items
      title: JobList
      description: One page of jobs, newest first; follow ``next`` (or the Link header) for older ones.
    JobResource:
      properties:
        id:
          type: string
          title: Id
        kind:
          type: string
          enum:
          - floorplan
          - layout
          title: Kind
        status:
          type: string
          enum:
          - queued
          - running
          - succeeded
          - failed
          - canceled
          title: Status
        stage:
          type: string
          title: Stage
        progress:
          type: integer
          maximum: 100.0
          minimum: 0.0
          title: Progress
          description: Overall progress in percent; it never goes backwards.
        message:
          type: string
          title: Message
        created_at:
          type: string
          format: date-time
          title: Created At
        updated_at:
          type: string
          format: date-time
          title: Updated At
        started_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Started At
        finished_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Finished At
        attempts:
          type: integer
          title: Attempts
        cancel_requested:
          type: boolean
          title: Cancel Requested
        options:
          additionalProperties: true
          type: object
          title: Options
        input:
          $ref: '#/components/schemas/JobInput'
        callback_url:
          anyOf:
          - type: string
          - type: 'null'
          title: Callback Url
        error:
          anyOf:
          - $ref: '#/components/schemas/Problem'
          - type: 'null'
        artifacts:
          items:
            $ref: '#/components/schemas/Artifact'
          type: array
          title: Artifacts
        timings:
          additionalProperties:
            type: number
          type: object
          title: Timings
        links:
          $ref: '#/components/schemas/JobLinks'
      type: object
      required:
      - id
      - kind
      - status
      - stage
      - progress
      - message
      - created_at
      - updated_at
      - attempts
      - cancel_requested
      - options
      - input
      - artifacts
      - timings
      - links
      title: JobResource
      description: 'A job: status (an extensible enum), stage, monotonic progress 0-100, timestamps (UTC), links.'
    Problem:
      properties:
        type:
          type: string
          title: Type
          description: URI reference naming the problem type.
          default: about:blank
        title:
          type: string
          title: Title
        status:
          type: integer
          title: Status
        detail:
          anyOf:
          - type: string
          - type: 'null'
          title: Detail
        instance:
          anyOf:
          - type: string
          - type: 'null'
          title: Instance
        errors:
          anyOf:
          - items:
              $ref: '#/components/schemas/InvalidParam'
            type: array
          - type: 'null'
          title: Errors
          description: Validation errors, one per invalid member.
      type: object
      required:
      - title
      - status
      title: Problem
      description: An RFC 9457 problem details object.
    ValidationError:
      properties:
        loc:
          items:
            anyOf:
            - type: string
            - type: integer
          type: array
          title: Location
        msg:
          type: string
          title: Message
        type:
          type: string
          title: Error Type
        input:
          title: Input
        ctx:
          type: object
          title: Context
      type: object
      required:
      - loc
      - msg
      - type
      title: ValidationError
    WebhookEvent:
      properties:
        type:
          type: string
          enum:
          - job.succeeded
          - job.failed
          - job.canceled
          - job.progress
          title: Type
        timestamp:
          type: string
          format: date-time
          title: Timestamp
        data:
          $ref: '#/components/schemas/WebhookEventData'
      type: object
      required:
      - type
      - timestamp
      - data
      title: WebhookEvent
      description: 'Body of a webhook (Standard Webhooks: type, timestamp, data); signed in webhook-* headers.'
    WebhookEventData:
      properties:
        id:
          type: string
          title: Id
        kind:
          type: string
          title: Kind
        status:
          type: string
          enum:
          - queued
          - running
          - succeeded
          - failed
          - canceled
          title: Status
        progress:
          type: integer
          title: Progress
        stage:
          type: string
          title: Stage
        links:
          additionalProperties:
            type: string
          type: object
          title: Links
      type: object
      required:
      - id
      - kind
      - status
      - progress
      - stage
      - links
      title: WebhookEventData
  securitySchemes:
    HTTPBearer:
      type: http
      description: An API key from `montescan keys create`.
      scheme: bearer
